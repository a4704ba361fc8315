"""Authenticated messages between topside and vehicle: a 13-byte envelope around the codec's bytes.

Theory of operation
-------------------
Every message that crosses the link is sealed by its sender with the mission
key and verified where it enters the receiving process; the link relay in
between has no key and carries the sealed bytes unchanged (their 13 bytes are
shaped and counted like any other). The envelope, modelled on MAVLink 2
signing (link id + 48-bit timestamp + 48-bit signature = 13 bytes)::

    byte 0       0xE0 | sender      marker (top 3 bits 111) + sender id (1..31)
    bytes 1-6    counter            big-endian 48 bits, 10 us units since 2015-01-01 UTC
    bytes 7-12   tag                HMAC-SHA256(key, DOMAIN || bytes 0-6 || payload)[:6]
    bytes 13-    payload            the codec's bytes (shared/codec.py), unchanged

13 bytes per message, the same as MAVLink 2 signing. The marker byte is a
msgpack negative fixint, which never starts a codec message (those start with
an array header, 0x9X or 0xDC), so a sealed message and a plain one can never
be mistaken for each other: a plain codec message where a sealed one is
expected is "unkeyed", anything else that does not parse is "malformed".

Why HMAC-SHA256 from the standard library: no new dependency on the vehicle,
a constant-time tag compare (:func:`hmac.compare_digest`), and the primitive
MAVLink 2 signing itself uses (SHA-256 over key + message, truncated to 48
bits), which is well studied when truncated. 48 bits means a forger's chance
per attempt is 2**-48; at 80 bps (a 13-byte message every 1.3 s at best) that
is one success in about 10**7 years of trying, and every failure is counted.

The counter is a timestamp (MAVLink's unit and epoch), so it needs no
persistence and keeps increasing across restarts; within a process it never
goes backwards or repeats (:class:`Counter`: ``max(last + 1, now)``).

:class:`ReplayGuard` (one per receiving process) refuses a counter it has
already accepted from that sender, and anything older than its window. Because
the counter is a timestamp, not a dense sequence number, a bitmap of 64
consecutive values (IPsec/DTLS) would cover only 640 us; the window here is
instead *the last ``window`` counters accepted* from each sender: a counter is
accepted once if it is above the oldest of them (and not already among them),
so messages the link's priority queues reorder are still accepted, each once.
A guard also refuses counters more than ``max_age_s`` older than its own clock,
which bounds what a replay recorded before a receiver restart can do (the
guard's memory is lost on restart; receivers de-duplicate labels by image and
commands by id besides).

Errors are one type, :class:`AuthError`, with a ``reason`` from
:data:`REASONS`; receive paths count refusals per reason
(:class:`Refusals`). Pure: nothing here reads a file or a socket; key files
are ``shared/keyfile.py``.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from shared.codec import bytes_of
from shared.errors import CorobotError
from shared.ratelog import RateGate

__all__ = [
    "KEY_BYTES", "TAG_BYTES", "COUNTER_BYTES", "HEADER_BYTES", "OVERHEAD_BYTES", "MARKER", "DOMAIN",
    "COUNTER_EPOCH_UNIX_S", "COUNTER_UNITS_PER_S", "COUNTER_MAX", "REASONS", "Sender", "AuthError", "Opened",
    "tag", "seal", "open_", "is_sealed", "peel", "as_bytes", "counter_at", "Counter", "Sealer", "ReplayGuard", "Verifier",
    "Refusals", "key_id", "check_key",
]

KEY_BYTES = 32
TAG_BYTES = 6
COUNTER_BYTES = 6
HEADER_BYTES = 1 + COUNTER_BYTES          # marker/sender + counter: what the tag covers besides the payload
OVERHEAD_BYTES = HEADER_BYTES + TAG_BYTES  # 13
MARKER = 0xE0
_SENDER_MASK = 0x1F
#: Domain separation: a tag made for anything else with the same key never verifies here.
DOMAIN = b"corobot/auth/v1\x00"
#: MAVLink 2 signing's timestamp: 10 us units since 2015-01-01 00:00:00 UTC.
COUNTER_EPOCH_UNIX_S = 1420070400
COUNTER_UNITS_PER_S = 100_000
COUNTER_MAX = 2 ** (8 * COUNTER_BYTES) - 1

REASONS = ("forged", "replayed", "unkeyed", "malformed")


class Sender(enum.IntEnum):
    """Who sealed a message (byte 0's low 5 bits). Append-only, like the codec's tables."""

    VEHICLE = 1
    TOPSIDE = 2   # the operator station
    COMMAND = 3   # ``corobot command``


class AuthError(CorobotError):
    """A message was refused: ``reason`` is one of :data:`REASONS`, ``detail`` says why."""

    def __init__(self, reason: str, detail: str) -> None:
        assert reason in REASONS, reason
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True, slots=True)
class Opened:
    """A verified envelope: who sealed it, its counter, and the codec bytes inside."""

    sender: int
    counter: int
    payload: bytes


def check_key(key: Any) -> bytes:
    """``key`` as bytes if it is a 32-byte mission key; ValueError otherwise."""
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"a mission key is {KEY_BYTES} bytes, got "
                         f"{len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}")
    return bytes(key)


def key_id(key: bytes) -> str:
    """8 hex digits naming a key (not revealing it), for logs: both ends should show the same."""
    return hashlib.sha256(b"corobot/key-id\x00" + check_key(key)).hexdigest()[:8]


def _header(sender: int, counter: int) -> bytes:
    if not 1 <= int(sender) <= _SENDER_MASK:
        raise ValueError(f"sender id must be in 1..{_SENDER_MASK}, got {sender}")
    if not 0 <= counter <= COUNTER_MAX:
        raise ValueError(f"counter must be in 0..2**48-1, got {counter}")
    return bytes((MARKER | int(sender),)) + counter.to_bytes(COUNTER_BYTES, "big")


def tag(key: bytes, sender: int, counter: int, payload: bytes) -> bytes:
    """The 6-byte tag of (sender, counter, payload) under ``key``."""
    mac = hmac.new(check_key(key), DOMAIN + _header(sender, counter) + bytes(payload), hashlib.sha256)
    return mac.digest()[:TAG_BYTES]


def seal(key: bytes, sender: int, counter: int, payload: bytes) -> bytes:
    """The sealed message: 13 bytes of envelope, then ``payload`` unchanged."""
    payload = bytes(payload)
    header = _header(sender, counter)
    mac = hmac.new(check_key(key), DOMAIN + header + payload, hashlib.sha256).digest()[:TAG_BYTES]
    return header + mac + payload


def as_bytes(data: Any) -> bytes:
    """bytes of bytes-like or ``zenoh.ZBytes`` data; AuthError('malformed') for anything else."""
    raw = bytes_of(data)
    if raw is None:
        raise AuthError("malformed", f"expected bytes, got {type(data).__name__}")
    return raw


def _split(raw: bytes) -> tuple[int, int, bytes, bytes]:
    """(sender, counter, tag, payload) of envelope-shaped bytes; AuthError unkeyed/malformed otherwise."""
    if not raw:
        raise AuthError("malformed", "empty payload (0 bytes)")
    first = raw[0]
    if 0x90 <= first <= 0x9F or first in (0xDC, 0xDD):
        raise AuthError("unkeyed", "a plain codec message without an authentication envelope")
    if first & ~_SENDER_MASK & 0xFF != MARKER or first & _SENDER_MASK == 0:
        raise AuthError("malformed", f"not an authentication envelope (first byte 0x{first:02x})")
    if len(raw) <= OVERHEAD_BYTES:
        raise AuthError("malformed", f"{len(raw)} bytes: shorter than the {OVERHEAD_BYTES}-byte envelope "
                                     f"plus a payload")
    return (first & _SENDER_MASK, int.from_bytes(raw[1:HEADER_BYTES], "big"),
            raw[HEADER_BYTES:OVERHEAD_BYTES], raw[OVERHEAD_BYTES:])


def is_sealed(data: Any) -> bool:
    """Whether ``data`` has the envelope's shape (says nothing about its tag)."""
    try:
        _split(as_bytes(data))
    except AuthError:
        return False
    return True


def peel(data: Any) -> bytes:
    """The payload inside an envelope, *not verified* (for the keyless relay); AuthError if not one."""
    return _split(as_bytes(data))[3]


def _sender_name(sender: int) -> str:
    try:
        return Sender(sender).name.lower()
    except ValueError:
        return f"sender {sender}"


def open_(key: bytes, data: Any, *, allowed: Iterable[int] | None = None) -> Opened:
    """Verify an envelope's tag and return what it holds; AuthError (forged/unkeyed/malformed) otherwise.

    ``allowed``: the sender ids this receiver accepts; a genuine message from
    another sender (e.g. the vehicle's own message reflected back to it) is
    refused as ``replayed``. No replay check here: that is :class:`ReplayGuard`.
    """
    raw = as_bytes(data)
    sender, counter, got, payload = _split(raw)
    want = hmac.new(check_key(key), DOMAIN + raw[:HEADER_BYTES] + payload, hashlib.sha256).digest()[:TAG_BYTES]
    if not hmac.compare_digest(got, want):
        raise AuthError("forged", f"tag does not verify (claims {_sender_name(sender)}; wrong key, or altered)")
    if allowed is not None and sender not in set(allowed):
        raise AuthError("replayed", f"genuine message sealed by {_sender_name(sender)}, which does not send "
                                    f"here (reflected back?)")
    return Opened(sender, counter, payload)


def counter_at(unix_s: float) -> int:
    """The counter value of a UNIX time (clamped to the 48-bit range)."""
    return min(COUNTER_MAX, max(0, int((unix_s - COUNTER_EPOCH_UNIX_S) * COUNTER_UNITS_PER_S)))


class Counter:
    """Monotonic 48-bit counter: ``max(last + 1, now)`` in 10 us units; never repeats within a process."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._last = -1

    def next(self) -> int:
        value = max(self._last + 1, counter_at(self._clock()))
        if value > COUNTER_MAX:
            raise OverflowError("authentication counter exhausted (year 2104)")
        self._last = value
        return value


class Sealer:
    """Seals outgoing payloads as one sender with one key."""

    def __init__(self, key: bytes, sender: int, clock: Callable[[], float] = time.time) -> None:
        self.key = check_key(key)
        self.sender = Sender(sender)
        self.counter = Counter(clock)

    def seal(self, payload: bytes) -> bytes:
        return seal(self.key, self.sender, self.counter.next(), payload)


@dataclass
class _Window:
    floor: int = -1                          # every counter <= floor is refused
    seen: set[int] = field(default_factory=set)


class ReplayGuard:
    """Per sender, accepts each counter once, within a window of the last ``window`` accepted counters.

    ``max_age_s``: refuse counters that many seconds older than the receiver's
    clock (``now_counter`` given to :meth:`check`); None disables the check.
    """

    def __init__(self, window: int = 256, max_age_s: float | None = 3600.0,
                 floors: dict[int, int] | None = None) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.max_age = None if max_age_s is None else int(max_age_s * COUNTER_UNITS_PER_S)
        # floors: per sender, the newest counter a previous run of this receiver accepted
        # (:meth:`newest`); everything up to it is refused, so a restart forgets no replay
        self._senders: dict[int, _Window] = {int(s): _Window(floor=int(c)) for s, c in (floors or {}).items()}

    def newest(self) -> dict[int, int]:
        """Per sender, the newest counter accepted (or the floor it started from): what to keep across a restart."""
        return {s: max(w.seen, default=w.floor) for s, w in self._senders.items()}

    def check(self, sender: int, counter: int, now_counter: int | None = None) -> None:
        """Record ``counter`` from ``sender`` as seen; AuthError("replayed") if seen before or too old."""
        w = self._senders.setdefault(int(sender), _Window())
        if self.max_age is not None and now_counter is not None and counter < now_counter - self.max_age:
            raise AuthError("replayed", f"counter {(now_counter - counter) / COUNTER_UNITS_PER_S:.0f} s older "
                                        f"than this receiver's clock (a recording, or clocks far apart?)")
        if counter <= w.floor:
            raise AuthError("replayed", f"counter older than the replay window of {_sender_name(sender)} "
                                        f"({(w.floor - counter) / COUNTER_UNITS_PER_S:.3f} s before it)")
        if counter in w.seen:
            raise AuthError("replayed", f"counter already accepted from {_sender_name(sender)}")
        w.seen.add(counter)
        if len(w.seen) > self.window:
            oldest = min(w.seen)
            w.seen.discard(oldest)
            w.floor = oldest


class Verifier:
    """A receiver's whole check: tag, allowed senders, replays. ``open(data) -> payload bytes`` or AuthError."""

    def __init__(self, key: bytes, allowed: Iterable[int], *, guard: ReplayGuard | None = None,
                 clock: Callable[[], float] | None = time.time) -> None:
        self.key = check_key(key)
        self.allowed = frozenset(int(s) for s in allowed)
        self.guard = guard or ReplayGuard()
        self._clock = clock

    def open(self, data: Any) -> bytes:
        opened = open_(self.key, data, allowed=self.allowed)
        now = counter_at(self._clock()) if self._clock is not None else None
        self.guard.check(opened.sender, opened.counter, now)
        return opened.payload


class Refusals:
    """Counts refusals per reason and says when one is worth logging (at most once per ``every_s`` per reason)."""

    def __init__(self, every_s: float = 60.0) -> None:
        self.every_s = float(every_s)
        self.counts: dict[str, int] = {r: 0 for r in REASONS}
        self._gate = RateGate(self.every_s)

    def count(self, reason: str, now_s: float) -> bool:
        """Count one refusal; True if the caller should log it now."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return self._gate.admit(reason, now_s) is not None

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        return " ".join(f"{r}={n}" for r, n in self.counts.items())
