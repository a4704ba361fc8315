from corobot.cli import entry

entry()
