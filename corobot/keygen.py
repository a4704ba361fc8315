"""``corobot keygen PATH``: write a new mission key (32 random bytes as 64 hex digits) to PATH, mode 0600.

Give the same file to ``corobot vehicle --key``, ``corobot topside --key`` and
``corobot command --key`` (copy it to each host by scp or a USB stick, never
in clear over the topside network): every message between topside and the
vehicle then carries a 13-byte authentication tag, and forged, replayed and
unkeyed labels, commands and label requests are refused. ``corobot rehearse``
makes one per mission by itself (``mission.key`` in the mission folder). The
key id printed (also in each process's log) lets you check that every host
holds the same key without showing it.
"""

from __future__ import annotations

import argparse

from corobot.shared.keyfile import describe, write_key_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", help="key file to create (refused if it exists, unless --force)")
    parser.add_argument(
        "--force", action="store_true", help="replace an existing key file (every process then needs the new one)"
    )


def run(args: argparse.Namespace) -> int:
    key = write_key_file(args.path, force=args.force)
    print(f"wrote a new mission key to {args.path} (mode 0600, {describe(key)})")
    return 0
