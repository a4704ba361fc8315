"""``corobot <command>``: dispatch to the CLI module of the part that owns the command.

Each command module exposes ``add_arguments(parser)`` and ``run(args) -> int``;
argparse lives only in those modules and here. Errors corobot raises on purpose
(:class:`shared.errors.CorobotError`) are printed as one line naming what is
wrong and exit with status 2 (bad command line, config or input file), or 1 for
a fault at run time (:class:`shared.errors.FaultError`: a port in use, a hub or
autopilot that never answered; an OSError writing a file) -- never a bare
traceback. A SIGINT / SIGTERM that arrives while a process is still waiting to
start (:class:`shared.lifecycle.Stopped`) is a clean stop, status 0.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help). Imported lazily so --help is instant.
COMMANDS = {
    "rehearse": ("corobot.sim.rehearsal.rehearse", "run sim, vehicle, link relay and topside as separate processes over Zenoh"),
    "experiment": ("corobot.sim.study.experiment_cli", "run (or resume) the paper's study in one process and plot it"),
    "plot": ("corobot.sim.study.plot_cli", "regenerate a study's figures and summary from its saved results"),
    "calibrate": ("corobot.sim.study.calibrate", "find the world regime that reproduces the paper's gains over the lawnmower"),
    "vehicle": ("corobot.vehicle.cli", "the onboard mission executive as a long-running node"),
    "topside": ("corobot.topside.cli", "the operator station: shows label requests to an operator, sends labels back"),
    "command": ("corobot.topside.command_cli", "send an operator command (start, pause, resume, abort, set-selector)"),
    "link": ("corobot.link.cli", "carry each side's messages across the link: a shaped relay, or one side next to its modem"),
    "modem-water": ("corobot.sim.modems.water", "two emulated modems on serial ptys joined by a channel preset (split-link rehearsal)"),
    "camera": ("corobot.vehicle.camera.cli", "a real camera (V4L2, RTP stream, stills folder) answering the vehicle's image query"),
    "sim": ("corobot.sim.autopilot.cli", "the kinematic vehicle simulator as a MAVLink 2 autopilot, with its camera"),
    "replay": ("corobot.topside.replay", "play a mission's record back to Foxglove and/or a topside network, at any speed"),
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
        prog="corobot",
        description="Co-robotic exploration with active reward learning over bandwidth-limited links.")
    parser.add_argument("--version", action=_VersionAction,
                        help="print corobot's version and revision and the numeric libraries' versions, then exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        if name != chosen:
            sub.add_parser(name, help=help_text)
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip().split("\n\n")[0],
                           formatter_class=HelpFormatter)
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
    try:
        from threadpoolctl import threadpool_limits
        # Our matrices are tiny; multi-threaded BLAS on them is up to 100x slower (thread hand-off).
        threadpool_limits(1)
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
    except KeyboardInterrupt:
        print(f"corobot {args.command}: interrupted", file=sys.stderr)
        return 130
