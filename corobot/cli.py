"""``corobot <command>``: dispatch to the CLI module of the part that owns the command.

Each command module exposes ``add_arguments(parser)`` and ``run(args) -> int``;
argparse lives only in those modules and here. Errors corobot raises on purpose
(:class:`shared.errors.CorobotError`) are printed as one line naming what is
wrong and exit with status 2 -- never a bare traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help). Imported lazily so --help is instant.
COMMANDS = {
    "experiment": ("sim.experiment_cli", "run (or resume) the paper's study in one process and plot it"),
    "plot": ("sim.plot_cli", "regenerate a study's figures and summary from its saved results"),
}


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    parser = argparse.ArgumentParser(
        prog="corobot",
        description="Co-robotic exploration with active reward learning over bandwidth-limited links.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip().split("\n\n")[0],
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        module.add_arguments(p)
        modules[name] = module
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    from shared.errors import CorobotError
    parser, modules = build_parser()
    args = parser.parse_args(argv)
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
        return 2
    except KeyboardInterrupt:
        print(f"corobot {args.command}: interrupted", file=sys.stderr)
        return 130
