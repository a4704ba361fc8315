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
