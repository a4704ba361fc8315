"""A process that does not stop on Ctrl-C is asked for its threads' stacks before rehearse kills it.

The child runs the real ``corobot`` entry point (so the dump handler is the one every command installs),
with a command that ignores SIGINT and blocks in a function named for the test to find.
"""

import subprocess
import sys
import time

from corobot.sim.rehearsal.rehearse import stop_all

STUCK_CHILD = """
import signal, sys, threading, time
import corobot.cli

def stuck_in_a_shutdown_that_never_ends():
    print("ready", flush=True)
    threading.Event().wait()  # blocks in a lock acquire, where no Python-level handler runs

def main():
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stuck_in_a_shutdown_that_never_ends()

corobot.cli.main = main
sys.argv = ["corobot", "vehicle"]
corobot.cli.entry()
"""


def _start(tmp_path, name, code=STUCK_CHILD):
    """The child, once it has said "ready" (a Ctrl-C during the interpreter's start-up can be lost)."""
    with open(tmp_path / f"{name}.out", "w") as console:  # the child keeps its own copy of the handle
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=console, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and "ready" not in (tmp_path / f"{name}.out").read_text():
        time.sleep(0.05)
    return proc


def test_a_process_that_ignores_ctrl_c_leaves_its_stack_then_is_killed(tmp_path, capsys):
    proc = _start(tmp_path, "vehicle")
    codes = stop_all({"vehicle": proc}, timeout_s=0.5)
    assert codes == {"vehicle": -9}
    dump = (tmp_path / "vehicle.out").read_text()
    assert "most recent call first" in dump, dump  # faulthandler's header, per thread
    assert "stuck_in_a_shutdown_that_never_ends" in dump, dump
    assert "vehicle did not stop within 0.5 s" in capsys.readouterr().err


def test_processes_that_stop_are_not_asked_for_stacks(tmp_path, capsys):
    proc = _start(tmp_path, "sim", 'import time; print("ready", flush=True); time.sleep(60)')
    assert stop_all({"sim": proc}, timeout_s=10) == {"sim": -2}  # SIGINT's KeyboardInterrupt, uncaught
    assert "did not stop" not in capsys.readouterr().err
