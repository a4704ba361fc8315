"""The shared CLI list parsing (shared/cli_support.py): a list of names from a fixed set."""

import argparse

import pytest

from corobot.shared.cli_support import comma_list, one_of


def test_a_list_of_known_names_parses_and_an_unknown_one_is_named_with_the_allowed_ones():
    parse = comma_list(one_of(("kernel", "nearest")))
    assert parse("nearest, kernel") == ("nearest", "kernel")
    with pytest.raises(argparse.ArgumentTypeError, match="kernel / nearest, got 'nearest,splines'"):
        parse("nearest,splines")
