"""The mission flags every command shares (shared/cli_support.py): one definition, one validator, the same
one-line refusal everywhere (issue 20: `--time-scale inf` was accepted by vehicle, topside and sim, refused by
link). Run in-process through corobot.cli.main, as a user's command line would be."""

from __future__ import annotations

import pytest

from corobot.cli import main

TIME_SCALE = ("vehicle", "topside", "sim", "link", "command", "rehearse")
MISSION = ("vehicle", "topside", "sim", "link", "command", "rehearse", "replay")


def refusal(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    return err[-1]


@pytest.mark.parametrize("command", TIME_SCALE)
@pytest.mark.parametrize("value", ["inf", "nan", "0", "-2", "1e9", "fast"])
def test_every_command_refuses_the_same_bad_time_scales(capsys, command, value):
    line = refusal(capsys, [command, "--time-scale", value])
    assert line.startswith(f"corobot {command}: error: argument --time-scale: "), line


@pytest.mark.parametrize("command", MISSION)
def test_every_command_refuses_a_mission_id_that_is_no_key_chunk(capsys, command):
    line = refusal(capsys, [command, "--mission", "dive 7/*"])
    assert line.startswith(f"corobot {command}: error: argument --mission: expected 1-32 chars"), line


@pytest.mark.parametrize("command", ["vehicle", "topside", "link", "sim"])
def test_an_unknown_flag_is_reported_by_the_command_not_by_corobot(capsys, command):
    line = refusal(capsys, [command, "--bogus", "3"])
    assert line == f"corobot {command}: error: unrecognized arguments: --bogus 3"


def test_valid_values_pass_the_shared_validators():
    import argparse

    from corobot.shared.cli_support import add_mission_argument, add_time_scale_argument

    p = argparse.ArgumentParser()
    add_mission_argument(p)
    add_time_scale_argument(p)
    args = p.parse_args(["--mission", "dive7.a-b_c", "--time-scale", "40"])
    assert (args.mission, args.time_scale) == ("dive7.a-b_c", 40.0)
    assert p.parse_args([]).time_scale is None  # None: the config (TOML, then its default) decides


# -- bad input refused at start, in one line (issue 17 item 7) ----------------------------------------------


def vehicle(tmp_path, *extra):
    return [
        "vehicle",
        "--area",
        "9x9",
        "--cell-size-m",
        "2",
        "--insecure",
        "--listen",
        "tcp/127.0.0.1:1",
        "--data",
        str(tmp_path / "v"),
        *extra,
    ]


def test_a_thumbnail_budget_below_the_smallest_jpeg_is_refused_at_start(tmp_path, capsys):
    from corobot.vehicle.thumbnail import smallest_thumbnail_bytes

    assert 141 <= smallest_thumbnail_bytes() < 200  # 8x8 grayscale at quality 1: headers, mostly
    assert main(vehicle(tmp_path, "--thumbnail-bytes", "100")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"corobot vehicle: error: thumbnail_bytes: must be at least {smallest_thumbnail_bytes()} bytes "
        f"(the smallest JPEG thumbnail: 8x8 px, grayscale, quality 1), got 100"
    ]
    assert not (tmp_path / "v").exists()  # refused before anything was made


def test_an_area_too_large_for_memory_is_refused(capsys, tmp_path):
    line = refusal(capsys, ["vehicle", "--area", "100000x100000", "--cell-size-m", "2", "--insecure"])
    assert line.startswith(
        "corobot vehicle: error: argument --area: 100000x100000 is 10,000,000,000 cells; at most 1,000,000"
    ), line


@pytest.mark.parametrize("command", ["vehicle", "topside"])
def test_a_key_file_that_never_ends_is_refused_at_once(tmp_path, capsys, command):
    """--key /dev/zero used to hang both (read to the end, forever)."""
    argv = (
        ["vehicle", "--area", "9x9", "--cell-size-m", "2", "--listen", "tcp/127.0.0.1:1"]
        if command == "vehicle"
        else ["topside", "--operator", "web", "--web-port", "0", "--listen", "tcp/127.0.0.1:1"]
    )
    assert main([*argv, "--data", str(tmp_path / "d"), "--key", "/dev/zero"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert (
        err == f"corobot {command}: error: --key: mission key file /dev/zero is not a key: it holds more than "
        f"4096 bytes"
    ), err


@pytest.mark.parametrize(
    "argv",
    [
        ["vehicle", "--area", "9x9", "--cell-size-m", "2", "--insecure", "--listen", "tcp/127.0.0.1:1"],
        ["topside", "--operator", "web", "--web-port", "0", "--insecure", "--listen", "tcp/127.0.0.1:1"],
        ["link", "--vehicle-listen", "tcp/127.0.0.1:0", "--topside-listen", "tcp/127.0.0.1:0"],
    ],
    ids=lambda a: a[0],
)
def test_a_data_folder_that_cannot_be_made_is_the_same_line_and_status_everywhere(capsys, argv):
    """/sys refuses mkdir even to root, as a read-only folder does (the topside said status 1, the others 2)."""
    assert main([*argv, "--data", "/sys/corobot-test/data"]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith(f"corobot {argv[0]}: error: --data: cannot create folder /sys/corobot-test/data: "), line
