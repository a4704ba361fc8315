"""``corobot <command>``: dispatch to the CLI module of the part that owns the command.

Each command module exposes ``add_arguments(parser)`` and ``run(args) -> int``;
argparse lives only in those modules and here. Errors corobot raises on purpose
(:class:`shared.errors.CorobotError`) are printed as one line naming what is
wrong and exit with status 2 (bad command line, config or input file), or 1 for
a fault at run time (:class:`shared.errors.FaultError`: a port in use, a hub or
autopilot that never answered; an OSError writing a file) -- never a bare
traceback. A SIGINT / SIGTERM that arrives while a process is still waiting to
start (:class:`shared.lifecycle.Stopped`) is a clean stop, status 0.

:func:`entry` (the ``corobot`` script, ``python -m corobot``) runs :func:`main`
and then exits at once: a Ctrl-C or SIGTERM before a command has installed its
own handlers (while it still imports) is status 130 / 143 with one line, never a
traceback; and once the command has returned, flushed its logs and run the
atexit handlers, the process ends with ``os._exit`` instead of tearing down the
interpreter. That teardown (freeing every module of numpy, scipy, numba,
scikit-learn, Zenoh) was what a stopped vehicle spent 0.5-1.7 s on after its
last log line (5.6 s under load), and a helper thread still inside a native
library at teardown could abort the process ("FATAL: exception not rethrown").
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help). Imported lazily so --help is instant.
COMMANDS = {
    "rehearse": (
        "corobot.sim.rehearsal.rehearse",
        "run sim, vehicle, link relay and topside as separate processes over Zenoh",
    ),
    "experiment": ("corobot.sim.study.experiment_cli", "run (or resume) the paper's study in one process and plot it"),
    "plot": ("corobot.sim.study.plot_cli", "regenerate a study's figures and summary from its saved results"),
    "calibrate": (
        "corobot.sim.study.calibrate_cli",
        "find the world regime that reproduces the paper's gains over the lawnmower",
    ),
    "vehicle": ("corobot.vehicle.cli", "the onboard mission executive as a long-running node"),
    "topside": ("corobot.topside.cli", "the operator station: shows label requests to an operator, sends labels back"),
    "command": ("corobot.topside.command_cli", "send an operator command (start, pause, resume, abort, set-selector)"),
    "link": (
        "corobot.link.cli",
        "carry each side's messages across the link: a shaped relay, or one side next to its modem",
    ),
    "modem-transcript": (
        "corobot.link.transcript_cli",
        "print a split link's modem transcript: every byte each way, time-stamped",
    ),
    "modem-water": (
        "corobot.sim.modems.water",
        "two emulated modems on serial ptys joined by a channel preset (split-link rehearsal)",
    ),
    "camera": (
        "corobot.vehicle.camera.cli",
        "a real camera (V4L2, RTP stream, stills folder) answering the vehicle's image query",
    ),
    "sim": ("corobot.sim.autopilot.cli", "the kinematic vehicle simulator as a MAVLink 2 autopilot, with its camera"),
    "replay": (
        "corobot.topside.replay",
        "play a mission's record back to Foxglove and/or a topside network, at any speed",
    ),
    "keygen": ("corobot.keygen", "write a new mission key file (authenticates every message over the link)"),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a flag's default unless it is empty or the help text already says it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


class _VersionAction(argparse.Action):
    """``--version``: the line is built only when asked for (it reads package metadata and git)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from corobot.provenance import version_line

        print(version_line())
        parser.exit()


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, dict]:
    """The parser; only the chosen command's module is imported (so --help stays instant)."""
    parser = argparse.ArgumentParser(
        prog="corobot", description="Co-robotic exploration with active reward learning over bandwidth-limited links."
    )
    parser.add_argument(
        "--version",
        action=_VersionAction,
        help="print corobot's version and revision and the numeric libraries' versions, then exit",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        if name != chosen:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=help_text,
            description=(module.__doc__ or help_text).strip().split("\n\n")[0],
            formatter_class=HelpFormatter,
        )
        module.add_arguments(p)
        modules[name] = module
        parser.set_defaults(_command_parser=p)  # so an unknown flag is reported by the command's own parser
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    from corobot.shared.errors import CorobotError
    from corobot.shared.lifecycle import Stopped

    argv = sys.argv[1:] if argv is None else list(argv)
    parser, modules = build_parser(argv)
    args, extra = parser.parse_known_args(argv)
    if extra:  # "corobot vehicle: error: unrecognized arguments: ...", with the command's usage, not corobot's
        getattr(args, "_command_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if args.command is None:
        parser.print_help()
        return 2
    from corobot.shared.lifecycle import early_signal

    if early_signal():  # a Ctrl-C / SIGTERM during the imports that a library swallowed
        print(f"corobot {args.command}: {'terminated' if early_signal() == 15 else 'interrupted'}", file=sys.stderr)
        return 143 if early_signal() == 15 else 130
    try:
        from corobot.shared.threads import single_threaded_blas

        # Our matrices are tiny; multi-threaded BLAS on them is up to 100x slower (thread hand-off).
        single_threaded_blas()
        return int(modules[args.command].run(args) or 0)
    except CorobotError as exc:
        print(f"corobot {args.command}: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_status", 2)
    except Stopped:  # SIGINT / SIGTERM while waiting for a hub or the autopilot: a clean stop
        return 0
    except OSError as exc:  # a file or folder we could not make or write, said in one line
        where = f": {exc.filename}" if exc.filename else ""
        print(f"corobot {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        from corobot.shared.lifecycle import Terminated

        if isinstance(exc, Terminated):
            print(f"corobot {args.command}: terminated", file=sys.stderr)
            return 143
        print(f"corobot {args.command}: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The ``corobot`` script: :func:`main`, then a fast, quiet exit (see the module docstring)."""
    from corobot.shared.lifecycle import Terminated, install_early_handlers, install_stack_dump

    install_early_handlers()  # the commands' stop_on_signals replace them while they run
    install_stack_dump()  # kill -USR2: every thread's stack on stderr (a stuck process says where)
    command = next((a for a in sys.argv[1:] if not a.startswith("-")), "")
    name = f"corobot {command}".strip()
    try:
        rc = main()
    except Terminated:
        print(f"{name}: terminated", file=sys.stderr)
        rc = 143
    except KeyboardInterrupt:  # during the imports, before main's own handler
        print(f"{name}: interrupted", file=sys.stderr)
        rc = 130
    except Exception:
        # A signal inside a library's import that something swallowed leaves that library half-imported, and
        # the next import of it fails ("cannot load module more than once per process"): the signal's exit.
        from corobot.shared.lifecycle import early_signal

        if not early_signal():
            raise
        print(f"{name}: {'terminated' if early_signal() == 15 else 'interrupted'}", file=sys.stderr)
        rc = 143 if early_signal() == 15 else 130
    except SystemExit as exc:  # argparse: --help, a bad flag
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
        if not isinstance(exc.code, (int, type(None))):
            print(exc.code, file=sys.stderr)
    fast_exit(rc)


def fast_exit(rc: int) -> None:
    """Run the atexit handlers, flush logs and the standard streams, and end the process with ``os._exit``
    (no interpreter teardown); a plain exit if a non-daemon thread of ours still runs after 2 s."""
    import atexit
    import logging
    import os
    import threading

    signal_ignore_during_exit()
    try:
        atexit._run_exitfuncs()
    except Exception:  # noqa: BLE001 - a failing handler must not keep the process alive
        pass
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    # Zenoh's callback threads ("pyo3-closure") can outlive a closed session by a second or more; what they
    # run only hands payloads to inboxes nobody reads any more. Any other thread still working is waited for.
    import time

    deadline = time.monotonic() + 2.0
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon and "pyo3" not in t.name:
            t.join(max(0.0, deadline - time.monotonic()))
            if t.is_alive():
                sys.exit(rc)  # the interpreter joins it, as it would have without us
    os._exit(rc)


def signal_ignore_during_exit() -> None:
    """A second Ctrl-C while exiting must not interrupt the flush with a traceback."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):
            pass
