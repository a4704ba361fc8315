"""corobot link's two modes on the command line: a split side's flags resolve to a SplitConfig, a flag of the
other mode or a bad value is one error naming the flag; --help opens with what the command does."""

from __future__ import annotations

import argparse

import pytest

from corobot.link import cli
from corobot.link.relay_config import RelayConfig
from corobot.link.split_config import SplitConfig
from corobot.shared.errors import ConfigError


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    return parser.parse_args(list(argv))


def config(*argv: str):
    return cli.config_from_args(parse(*argv))


def test_a_split_side_resolves_its_own_network_and_modem():
    c = config(
        "--side",
        "vehicle",
        "--modem",
        "serial:/dev/ttyUSB0",
        "--baud",
        "9600",
        "--driver",
        "micromodem",
        "--preset",
        "whoi-psk5",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--mission",
        "dive7",
    )
    assert isinstance(c, SplitConfig)
    assert (c.side, c.port_url, c.baud, c.driver) == ("vehicle", "/dev/ttyUSB0", 9600, "micromodem")
    assert c.connect == ("tcp/127.0.0.1:7447",) and c.listen == ()
    assert c.link.vehicle_connect == ("tcp/127.0.0.1:7447",) and c.link.topside_connect == ()
    assert c.link.preset == "whoi-psk5" and c.link.mission_id == "dive7" and c.link.up.frame_bytes == 256
    t = config("--side", "topside", "--modem", "socket://10.0.0.5:4001", "--listen", "tcp/0.0.0.0:7448")
    assert t.port_url == "socket://10.0.0.5:4001" and t.baud == 19200 and t.driver == "transparent"
    assert t.link.topside_listen == ("tcp/0.0.0.0:7448",)


def test_without_side_it_is_the_relay_as_before():
    c = config("--vehicle-connect", "tcp/127.0.0.1:1", "--topside-connect", "tcp/127.0.0.1:2")
    assert isinstance(c, RelayConfig)


@pytest.mark.parametrize(
    "argv, field",
    [
        (
            [
                "--modem",
                "serial:/dev/ttyUSB0",
                "--vehicle-connect",
                "tcp/127.0.0.1:1",
                "--topside-connect",
                "tcp/127.0.0.1:2",
            ],
            "--modem",
        ),
        (["--connect", "tcp/127.0.0.1:1"], "--connect"),
        (
            [
                "--side",
                "vehicle",
                "--modem",
                "serial:/dev/x",
                "--topside-connect",
                "tcp/127.0.0.1:2",
                "--connect",
                "tcp/127.0.0.1:1",
            ],
            "--topside-connect",
        ),
        (
            ["--side", "vehicle", "--modem", "serial:/dev/x", "--vehicle-connect", "tcp/127.0.0.1:2"],
            "--vehicle-connect",
        ),
        (["--side", "vehicle", "--connect", "tcp/127.0.0.1:1"], "--modem"),
        (["--side", "vehicle", "--modem", "serial:"], "--modem"),
        (["--side", "topside", "--modem", "serial:/dev/x"], "--connect"),
        (
            ["--side", "topside", "--modem", "serial:/dev/x", "--connect", "tcp/127.0.0.1:1", "--baud", "12345"],
            "--baud",
        ),
        (
            ["--side", "topside", "--modem", "serial:/dev/x", "--connect", "tcp/127.0.0.1:1", "--time-scale", "10"],
            "--time-scale",
        ),
        (["--side", "topside", "--modem", "serial:/dev/x", "--connect", "bogus"], "topside_connect"),
    ],
)
def test_a_wrong_flag_is_one_error_naming_it(argv, field):
    with pytest.raises(ConfigError) as info:
        config(*argv)
    assert info.value.field == field
    assert "\n" not in str(info.value)


def test_help_opens_with_what_the_command_does_and_both_modes():
    parser = argparse.ArgumentParser(prog="corobot link")
    cli.add_arguments(parser)
    text = parser.format_help()
    body = text[text.index("\n\n") + 2 :]  # after the usage
    assert body.startswith("Carry each side's messages across a slow link")
    assert "corobot link --preset whoi-fsk0 --vehicle-connect" in body  # the relay's example, on one line
    assert "corobot link --side vehicle --modem serial:/dev/ttyUSB0 --baud 19200 --driver micromodem" in body
    assert body.index("Two modes") < body.index("options:")
    assert "argparse" not in body
    for flag in ("--side", "--modem", "--baud", "--driver", "--listen", "--connect"):
        assert flag in text


@pytest.mark.parametrize("final, expected", [(True, 41), (False, 41 + 1024)])
def test_a_restarted_side_continues_its_wire_ids_from_the_data_folder(tmp_path, final, expected):
    import json

    from corobot.link.split import WIRE_ID_MARGIN, SplitLink

    assert WIRE_ID_MARGIN == 1024
    data = tmp_path / "link"
    data.mkdir()
    stats = {
        "time_s": 50.0,
        "elapsed_s": 50.0,
        "final": final,
        "next_wire_id": 41,
        "restarts": 0,
        "directions": {"up": {"offered": {"messages": 3}}},
    }
    (data / "counters.json").write_text(
        json.dumps({"mission_id": "demo", "side": "vehicle", "mission_start_s": 0.0, "stats": stats})
    )
    c = config("--side", "vehicle", "--modem", "serial:/dev/null", "--connect", "tcp/127.0.0.1:1", "--data", str(data))
    link = SplitLink(c)
    assert link.core.endpoint.next_wire_id == expected
    s = link.core.stats()
    assert s["restarts"] == 1 and s["directions"]["up"]["offered"]["messages"] == 3
    other_side = SplitLink(
        config("--side", "topside", "--modem", "serial:/dev/null", "--connect", "tcp/127.0.0.1:1", "--data", str(data))
    )
    assert other_side.core.endpoint.next_wire_id == 0  # the vehicle's counters are not the topside's
    for side_link in (link, other_side):
        side_link.clock.close()


def test_the_modem_transcript_is_on_in_the_data_folder_and_its_flags_are_checked(tmp_path):
    side = ("--side", "vehicle", "--modem", "serial:/dev/null", "--connect", "tcp/127.0.0.1:1")
    assert config(*side).transcript_path is None  # no data folder, no file named: none
    assert config(*side, "--data", str(tmp_path)).transcript_path == str(tmp_path / "modem-transcript.jsonl")
    assert config(*side, "--data", str(tmp_path), "--transcript", "none").transcript_path is None
    assert config(*side, "--transcript", str(tmp_path / "t.jsonl")).transcript_path == str(tmp_path / "t.jsonl")
    for argv, flag in (
        ((*side, "--record"), "--record"),
        ((*side, "--transcript-max-mb", "0"), "--transcript-max-mb"),
        ((*side, "--transcript", " "), "--transcript"),
        (("--transcript", "t.jsonl", "--vehicle-connect", "tcp/127.0.0.1:1"), "--transcript"),
    ):
        with pytest.raises(ConfigError) as info:
            config(*argv)
        assert info.value.field == flag, argv
