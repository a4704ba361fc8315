"""Print a split link's modem transcript: every byte each way, with mission time and UTC.

``corobot modem-transcript FILE`` reads a transcript (``modem-transcript.jsonl``, and its ``.1``
predecessor if you name that) or a split side's mission record (``mission.mcap``, channel
``/link-<side>/modem``) and prints one line per chunk: mission seconds, UTC, side, ``>`` for bytes
written to the modem and ``<`` for bytes read from it, the byte count and the bytes as text
(non-printables escaped) or, with ``--hex``, as hex. Lines that are not records are skipped and
counted on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from corobot.shared.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "file", metavar="FILE", help="a modem transcript (.jsonl) or a split side's mission record (.mcap)"
    )
    parser.add_argument("--hex", action="store_true", help="print the bytes as hex instead of escaped text")
    parser.add_argument(
        "--dir",
        choices=("tx", "rx"),
        default=None,
        help="only one direction: tx (written to the modem) or rx (read from it)",
    )


def records(path: Path, bad: list):
    from corobot.link.transcript import read_transcript

    if path.suffix != ".mcap":
        yield from read_transcript(path, bad)
        return
    from corobot.shared.record import read_record

    messages, truncated = read_record(path)
    if truncated:
        bad.append((0, "the record is cut short (read up to its last complete chunk)"))
    for m in messages:
        if m.topic.startswith("/link-") and m.topic.endswith("/modem"):
            try:
                rec = json.loads(m.data)
                rec["data"] = bytes.fromhex(rec["hex"])
            except (ValueError, KeyError, TypeError) as exc:
                bad.append((0, str(exc)))
                continue
            yield rec


def run(args: argparse.Namespace) -> int:
    from corobot.link.transcript import render

    path = Path(args.file)
    if not path.is_file():
        raise ConfigError("FILE", f"no such file: {path}")
    bad: list = []
    try:
        for rec in records(path, bad):
            if args.dir is None or rec["dir"] == args.dir:
                print(render(rec, hex_dump=args.hex))
    except BrokenPipeError:  # `| head`
        return 0
    if bad:
        print(
            f"corobot modem-transcript: skipped {len(bad)} lines that are not records "
            f"(first: line {bad[0][0]}: {bad[0][1]})",
            file=sys.stderr,
        )
    return 0
