"""A simulated autopilot that speaks MAVLink 2: pure protocol core + socket shell.

``core`` (AutopilotCore: messages in, messages out, time passed in), ``missions``
(mission protocol state machine), ``params`` (parameter store), ``server``
(pymavlink socket shell + process main), ``cli`` (argparse for ``corobot sim``).
"""
