"""``corobot topside`` / ``corobot command`` argument handling: flags over TOML over defaults; one-line errors."""

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.messages import CommandKind
from corobot.topside import cli, command_cli

ROOT = Path(__file__).resolve().parents[2]


def parse(module, *argv):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(list(argv))


def test_flags_override_toml(tmp_path):
    toml = tmp_path / "t.toml"
    toml.write_text('mission = "dive3"\nepsilon = 0.2\nlabel_resend_s = 60.0\nconnect = ["tcp/10.0.0.1:7447"]\n')
    config = cli.config_from_args(
        parse(
            cli,
            "--config",
            str(toml),
            "--epsilon",
            "0.05",
            "--operator",
            "noisy",
            "--command-at",
            "5:start",
            "--command-at",
            "9:set-selector=regret",
            "--data",
            "/tmp/x",
        )
    )
    assert config.mission == "dive3" and config.label_resend_s == 60.0 and config.connect == ("tcp/10.0.0.1:7447",)
    assert config.epsilon == 0.05 and config.operator == "noisy" and config.data_dir == "/tmp/x"
    assert [c.command for c in config.scheduled_commands()] == [CommandKind.START, CommandKind.SET_SELECTOR]


def test_bad_flag_value_names_the_field():
    with pytest.raises(ConfigError, match="^delay_s: must be >= 0"):
        cli.config_from_args(parse(cli, "--delay-s", "-3"))
    with pytest.raises(ConfigError, match=r"^command_at\[0\]"):
        cli.config_from_args(parse(cli, "--command-at", "soon:start"))


def test_build_command():
    cmd = command_cli.build_command(parse(command_cli, "set-selector", "entropy", "--mission", "m2"), command_id=7)
    assert (cmd.mission_id, cmd.command_id, cmd.command, cmd.selector) == ("m2", 7, CommandKind.SET_SELECTOR, "entropy")
    assert command_cli.build_command(parse(command_cli, "resume")).command_id < 2**63
    with pytest.raises(ConfigError, match="unknown selector 'greedy'"):
        command_cli.build_command(parse(command_cli, "set-selector", "greedy"))
    with pytest.raises(ConfigError, match="--timeout-s"):
        command_cli.build_command(parse(command_cli, "start", "--timeout-s", "0"))


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["topside", "--world", "{tmp}/none.npz", "--data", "{tmp}/d"],
            "corobot topside: error: world: {tmp}/none.npz: world file not found",
        ),
        (["topside", "--epsilon", "2"], "corobot topside: error: epsilon: must be in [0, 1]"),
        (["topside", "--connect", "localhost"], "connect[0]: expected a Zenoh endpoint"),
        (["command", "start"], "--connect: give the topside network's endpoint"),
    ],
)
def test_cli_errors_are_one_line_exit_2(tmp_path, args, message):
    result = subprocess.run(
        [sys.executable, "-m", "corobot", *[a.replace("{tmp}", str(tmp_path)) for a in args]],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert result.returncode == 2, result.stderr
    assert message.replace("{tmp}", str(tmp_path)) in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "d").exists()  # nothing created for a station that could not start


def test_command_timing_follows_the_link_preset_unless_given():
    args = parse(command_cli, "start", "--preset", "whoi-fsk0")
    command_cli.build_command(args)
    assert (args.timeout_s, args.repeat_s) == pytest.approx((453.2, 226.6), abs=0.05)  # link_timing at 80 bps
    args = parse(command_cli, "start", "--preset", "whoi-fsk0", "--repeat-s", "60")
    command_cli.build_command(args)
    assert args.repeat_s == 60.0 and args.timeout_s == pytest.approx(453.2, abs=0.05)
    args = parse(command_cli, "start")
    command_cli.build_command(args)
    assert (args.timeout_s, args.repeat_s) == (30.0, 2.0)
    with pytest.raises(ConfigError, match="link.preset"):
        command_cli.build_command(parse(command_cli, "start", "--preset", "whoi-fsk9"))


def test_station_label_resend_follows_the_link_preset_unless_set(tmp_path):
    from corobot.link.presets import link_timing

    assert cli.config_from_args(parse(cli, "--link-preset", "iridium-sbd")).label_resend_s == pytest.approx(
        link_timing("iridium-sbd").label_resend_s
    )
    assert (
        cli.config_from_args(parse(cli, "--link-preset", "iridium-sbd", "--label-resend-s", "90")).label_resend_s == 90
    )
    toml = tmp_path / "t.toml"
    toml.write_text("label_resend_s = 60.0\n")
    assert cli.config_from_args(parse(cli, "--link-preset", "whoi-fsk0", "--config", str(toml))).label_resend_s == 60


def test_vehicle_request_ack_timeout_follows_the_link_preset():
    from corobot.link.presets import link_timing
    from corobot.vehicle import cli as vehicle_cli

    p = argparse.ArgumentParser()
    vehicle_cli.add_arguments(p)
    base = ["--observation", "learned", "--area", "10x10", "--cell-size-m", "2", "--insecure"]
    config = vehicle_cli.config_from_args(p.parse_args(base + ["--link-preset", "whoi-fsk0"]))
    assert config.node.request_ack_timeout_s == pytest.approx(link_timing("whoi-fsk0").request_ack_timeout_s)
    config = vehicle_cli.config_from_args(
        p.parse_args(base + ["--link-preset", "whoi-fsk0", "--request-ack-timeout-s", "50"])
    )
    assert config.node.request_ack_timeout_s == 50
