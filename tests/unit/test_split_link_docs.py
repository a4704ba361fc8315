"""docs/field.md's commands, as typed, parse with today's flags (corobot's own parser), and its split-link
commands resolve to a valid SplitConfig: the field guide cannot drift from the code."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from corobot.cli import build_parser
from corobot.link import cli as link_cli
from corobot.link.split_config import SplitConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "field.md"


def commands() -> list[list[str]]:
    text = DOC.read_text()
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("corobot "):
                out.append(shlex.split(line)[1:])
    return out


def test_every_corobot_command_in_the_field_guide_parses():
    found = commands()
    assert {argv[0] for argv in found} >= {"keygen", "modem-water", "vehicle", "link", "topside", "command"}
    for argv in found:
        parser, _ = build_parser(argv)
        parser.parse_args(argv)  # SystemExit (status 2) on an unknown flag or a bad value


def test_the_split_link_commands_resolve_to_both_sides():
    sides = set()
    for argv in commands():
        if argv[0] != "link":
            continue
        parser, _ = build_parser(argv)
        config = link_cli.config_from_args(parser.parse_args(argv))
        assert isinstance(config, SplitConfig)
        sides.add(config.side)
        assert config.link.mission_id == "dive7" and config.driver == "micromodem" and config.baud == 19200
    assert sides == {"vehicle", "topside"}
