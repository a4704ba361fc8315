"""Blackout windows, as the link CLI, rehearse and a TOML file give them: finite, 0 <= START < END."""

import math

import pytest

from corobot.link.relay_config import check_blackout, load_config, parse_blackout
from corobot.shared.errors import ConfigError

ENDPOINTS = dict(vehicle_listen=["tcp/127.0.0.1:7447"], topside_listen=["tcp/127.0.0.1:7448"])


def test_a_good_window_parses():
    assert parse_blackout("600:660") == (600.0, 660.0)
    assert parse_blackout("0:0.5") == (0.0, 0.5)


@pytest.mark.parametrize(
    "text, problem",
    [
        ("-10:-5", "START must be >= 0"),
        ("-1:5", "START must be >= 0"),
        ("0:inf", "must be finite"),
        ("nan:5", "must be finite"),
        ("5:5", "END must be after START"),
        ("9:3", "END must be after START"),
        ("5", "expected START:END"),
        ("a:b", "expected START:END"),
    ],
)
def test_a_bad_window_is_one_error_naming_the_flag(text, problem):
    with pytest.raises(ConfigError, match=problem) as err:
        parse_blackout(text)
    assert err.value.field == "--blackout"


def test_a_toml_file_is_held_to_the_same_rule(tmp_path):
    toml = tmp_path / "link.toml"
    toml.write_text("[up]\nblackouts = [[-5.0, 10.0]]\n")
    with pytest.raises(ConfigError, match=r"up.blackouts\[0\]: START must be >= 0"):
        load_config(str(toml), **ENDPOINTS)
    toml.write_text("[link]\nblackouts = [[600.0, 660.0]]\n")
    config = load_config(str(toml), **ENDPOINTS)
    assert config.up.blackouts == config.down.blackouts == ((600.0, 660.0),)


def test_check_blackout_refuses_infinity_either_end():
    with pytest.raises(ConfigError):
        check_blackout(-math.inf, 3)
    with pytest.raises(ConfigError):
        check_blackout(0, math.inf)


def test_connect_timeout_must_be_positive_and_finite():
    assert load_config(connect_timeout_s=2.5, **ENDPOINTS).connect_timeout_s == 2.5
    with pytest.raises(ConfigError, match="connect_timeout_s"):
        load_config(connect_timeout_s=0.0, **ENDPOINTS)
