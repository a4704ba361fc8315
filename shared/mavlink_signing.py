"""MAVLink 2 signing keys, shared by the simulator and the vehicle's adapter.

Theory of operation: a MAVLink 2 signing key is 32 bytes. People type it
either as 64 hex digits (those bytes) or as a passphrase, which is hashed with
SHA-256, the derivation MAVProxy's ``signing setup PASSPHRASE`` uses, so a key
given to ``corobot sim``, ``corobot vehicle`` and MAVProxy signs alike.

Pure and stdlib only: no pymavlink here, so config validation can call it
without opening anything.
"""

from __future__ import annotations

import hashlib

from shared.errors import ConfigError


def signing_key_bytes(text: str) -> bytes:
    """64 hex digits -> those 32 bytes; anything else is a passphrase -> SHA-256 of it (32 bytes).

    Raises :class:`ConfigError` (field ``signing_key``) for an empty or blank key.
    """
    text = text.strip()
    if not text:
        raise ConfigError("signing_key", "must not be empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass  # 64 characters but not hex: a passphrase that happens to be that long
    return hashlib.sha256(text.encode("utf-8")).digest()
