from corobot.cli import main

raise SystemExit(main())
