"""MAVLink 2 signing keys, shared by the simulator and the vehicle's adapter.

Theory of operation: a MAVLink 2 signing key is 32 bytes. People type it
either as 64 hex digits (those bytes) or as a passphrase, which is hashed with
SHA-256, the derivation MAVProxy's ``signing setup PASSPHRASE`` uses, so a key
given to ``corobot sim``, ``corobot vehicle`` and MAVProxy signs alike.

Incoming signatures are checked by :class:`SignatureGuard` (below), in place
of pymavlink's own check, which lets a forged frame lock out a genuine stream.

Pure and stdlib only: no pymavlink import here, so config validation can call it
without opening anything.
"""

from __future__ import annotations

import hashlib
import hmac
from typing import Any

from corobot.shared.errors import ConfigError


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


# -- verifying incoming signatures -------------------------------------------------------------

#: A new stream's first timestamp may be this far behind ours (MAVLink 2 signing spec: one minute, 10 us units).
NEW_STREAM_BEHIND = 60 * 100_000
#: Why a signed frame was refused (``SignatureGuard.refused`` keys; "unsigned" is counted by the guard's callback).
REFUSALS = ("forged", "replayed", "stale", "unsigned")
SIGNATURE_BLOCK_BYTES = 13  # link id (1) + timestamp (6) + signature (6)


def frame_signature(key: bytes, frame_without_signature: bytes) -> bytes:
    """The 6-byte MAVLink 2 signature: SHA-256(key || header .. CRC || link id || timestamp)[:6]."""
    return hashlib.sha256(bytes(key) + bytes(frame_without_signature)).digest()[:6]


class SignatureGuard:
    """Verifies a signed MAVLink 2 frame *before* it moves any replay state (pymavlink does it after).

    Theory of operation: pymavlink's ``MAVLink.check_signature`` records a
    stream's timestamp (stream = link id, system, component) and only then
    compares the signature. A single forged frame per link id, stamped 2**48-2
    with any signature, therefore makes every genuine frame of that stream
    "older" than the record: the stream is locked out, without the key. Here
    the order is reversed: (1) the signature must verify (constant-time
    compare), (2) then the timestamp must be newer than the stream's last
    accepted one, or, for a stream not seen before, at most one minute behind
    our own timestamp (the spec's rule); (3) only then is it recorded. A
    refused frame changes nothing but a counter in :attr:`refused`.

    :meth:`check` is pure (``now_timestamp`` is given); :meth:`install` puts it
    in place of a pymavlink ``MAVLink`` object's own check, with the object's
    signing timestamp as "now" and, as pymavlink does after a verified frame,
    ``signing.timestamp = max(ours, theirs)``.
    """

    def __init__(self, key: bytes, new_stream_behind: int = NEW_STREAM_BEHIND) -> None:
        if len(key) != 32:
            raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.new_stream_behind = int(new_stream_behind)
        self.streams: dict[tuple[int, int, int], int] = {}
        self.accepted = 0
        self.signed_by_key = 0  # frames whose signature verified, new or not (who may receive our stream)
        self.refused: dict[str, int] = {r: 0 for r in REFUSALS}
        self.last_refused: tuple[str, int, int] | None = None  # (reason, system, component) of the latest
        self._just_refused = False

    def check(self, frame: bytes, src_system: int, src_component: int, now_timestamp: int) -> bool:
        """Whether the signed ``frame`` (whole, signature block last) is genuine and new; refusals counted."""
        frame = bytes(frame)
        if len(frame) < SIGNATURE_BLOCK_BYTES + 12:
            return self._refuse("forged", src_system, src_component)
        link_id = frame[-13]
        timestamp = int.from_bytes(frame[-12:-6], "little")
        if not hmac.compare_digest(frame_signature(self.key, frame[:-6]), frame[-6:]):
            return self._refuse("forged", src_system, src_component)
        self.signed_by_key += 1
        stream = (link_id, int(src_system), int(src_component))
        last = self.streams.get(stream)
        if last is not None and timestamp <= last:
            return self._refuse("replayed", src_system, src_component)
        if last is None and timestamp + self.new_stream_behind < now_timestamp:
            return self._refuse("stale", src_system, src_component)
        if last is None and len(self.streams) >= 1024:  # genuine streams only, but bound it anyway
            self.streams.pop(next(iter(self.streams)))
        self.streams[stream] = timestamp
        self.accepted += 1
        return True

    def _refuse(self, reason: str, system: int, component: int) -> bool:
        self.refused[reason] += 1
        self.last_refused = (reason, int(system), int(component))
        self._just_refused = True
        return False

    def _unsigned(self, mav: Any, msg_id: int) -> bool:
        # pymavlink asks this for unsigned frames, and again for signed ones that failed check_signature
        if self._just_refused:
            self._just_refused = False
        else:
            self.refused["unsigned"] += 1
            self.last_refused = ("unsigned", -1, -1)
        return False

    def install(self, mav: Any) -> "SignatureGuard":
        """Use this guard for every frame ``mav`` (a pymavlink ``MAVLink``, signing set up) decodes."""

        def check_signature(msgbuf: Any, src_system: int, src_component: int) -> bool:
            self._just_refused = False
            ok = self.check(bytes(msgbuf), src_system, src_component, int(mav.signing.timestamp))
            if ok:
                mav.signing.timestamp = max(int(mav.signing.timestamp), int.from_bytes(bytes(msgbuf)[-12:-6], "little"))
            return ok

        mav.check_signature = check_signature
        mav.signing.allow_unsigned_callback = self._unsigned
        mav.corobot_guard = self
        return self

    @property
    def total_refused(self) -> int:
        return sum(self.refused.values())

    def why(self) -> str:
        """One line saying what was refused and what it likely means."""
        hints = {
            "forged": "signature does not verify (another signing key, or forged)",
            "replayed": "timestamp not newer than the stream's last (replayed)",
            "stale": "new stream more than a minute behind our clock (replayed, or its clock is behind)",
            "unsigned": "unsigned (signing off on the sender?)",
        }
        parts = [f"{n} {hints[r]}" for r, n in self.refused.items() if n]
        return "; ".join(parts) or "nothing refused"


def enable_signing(conn: Any, key: bytes) -> SignatureGuard:
    """pymavlink ``conn.setup_signing`` (sign outgoing, refuse unsigned), checked by a :class:`SignatureGuard`."""
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None)
    return SignatureGuard(key).install(conn.mav)


def guard_of(conn: Any) -> SignatureGuard | None:
    """The guard :func:`enable_signing` installed on ``conn`` (None: no signing)."""
    return getattr(getattr(conn, "mav", None), "corobot_guard", None)


class RateLimit:
    """True at most once per ``every_s`` of the caller's clock (no clock read here)."""

    def __init__(self, every_s: float = 60.0) -> None:
        self.every_s = float(every_s)
        self._last = -float("inf")

    def ready(self, now_s: float) -> bool:
        if now_s - self._last >= self.every_s:
            self._last = now_s
            return True
        return False
