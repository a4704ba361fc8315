"""shared.mavlink_signing: the one key derivation the simulator and the vehicle share."""

import hashlib

import pytest

from shared.errors import ConfigError
from shared.mavlink_signing import signing_key_bytes


def test_hex_key_is_its_bytes():
    assert signing_key_bytes("ab" * 32) == bytes([0xAB]) * 32


def test_passphrase_is_sha256_like_mavproxy():
    assert signing_key_bytes(" secret ") == hashlib.sha256(b"secret").digest()


def test_64_chars_not_hex_is_a_passphrase():
    text = "z" * 64
    assert signing_key_bytes(text) == hashlib.sha256(text.encode()).digest()


@pytest.mark.parametrize("text", ["", "   "])
def test_blank_key_is_a_config_error(text):
    with pytest.raises(ConfigError, match="signing_key"):
        signing_key_bytes(text)


def test_a_rehearsals_signing_key_file_is_a_passphrase_mavproxy_derives_alike(tmp_path):
    # MAVProxy's `signing key WORD` takes one word and hashes it with SHA-256; a 64-hex-digit file would
    # be read as raw key bytes by corobot but hashed by MAVProxy, and the two would never match.
    import argparse

    from sim.rehearsal.rehearse import add_security
    args = argparse.Namespace(insecure=False, no_signing=False)
    argvs = {"sim": [], "vehicle": [], "topside": []}
    add_security(args, tmp_path, argvs)  # adds the flags the processes get to argvs
    word = (tmp_path / "mavlink-signing.key").read_text().strip()
    assert len(word.split()) == 1 and len(word) != 64 and not word.startswith("-")
    assert "--signing-key" not in argvs["sim"] + argvs["vehicle"]  # never on a command line
    from shared.cli_support import signing_key_from_args
    for name in ("sim", "vehicle"):
        path = argvs[name][argvs[name].index("--signing-key-file") + 1]
        given = signing_key_from_args(argparse.Namespace(signing_key=None, signing_key_file=path), environ={})
        assert signing_key_bytes(given) == hashlib.sha256(word.encode()).digest()
        assert word not in " ".join(argvs[name])


def test_the_signing_key_comes_from_a_file_or_the_environment_never_the_command_line(tmp_path):
    import argparse
    import os

    from shared.cli_support import SIGNING_KEY_ENV, signing_key_from_args
    from shared.errors import ConfigError

    def ns(key=None, path=None):
        return argparse.Namespace(signing_key=key, signing_key_file=path)

    with pytest.raises(ConfigError, match="readable by every local user"):
        signing_key_from_args(ns(key="CorobotSigning1"), environ={})
    assert signing_key_from_args(ns(), environ={SIGNING_KEY_ENV: " word "}) == "word"
    assert signing_key_from_args(ns(), environ={}) is None
    f = tmp_path / "sign.key"
    f.write_text("CorobotSigning1\n")
    f.chmod(0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        signing_key_from_args(ns(path=str(f)), environ={})
    f.chmod(0o600)
    assert signing_key_from_args(ns(path=str(f)), environ={}) == "CorobotSigning1"
    with pytest.raises(ConfigError, match="not both"):
        signing_key_from_args(ns(path=str(f)), environ={SIGNING_KEY_ENV: "x"})
    with pytest.raises(ConfigError, match="more than 4096 bytes"):
        signing_key_from_args(ns(path="/dev/zero"), environ={})  # bounded: an error at once, not a hang
    with pytest.raises(ConfigError, match="not found"):
        signing_key_from_args(ns(path=str(tmp_path / "none")), environ={})
