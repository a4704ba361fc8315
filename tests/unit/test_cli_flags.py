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
