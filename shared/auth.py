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

13 bytes per message, the same as MAVLink 2 signing.

Runs (see ``shared/secure_port.py`` for who binds what, and docs/security.md):
a tag may also bind an 8-byte *binding*, ``run id (4) || nonce (4)``, that is
not sent: ``HMAC(key, DOMAIN_RUN || binding || header || payload)``. The
operator station picks the run id at its first start; a recording of an
earlier run (another run id) never verifies in this one, even under the same
mission id and key. To learn a run id, a *hello* envelope carries 4 more bytes
after the counter (byte 0's bit 0x10 says so; 17 bytes in all): the vehicle's
nonce, or the station's run id. A tag without a binding (all zero) is the
original format above, byte for byte. The marker byte is a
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

Counters: :class:`BootCounter` (what the processes use) is
``boot << 32 | milliseconds since this start`` from a *monotonic* clock and
a boot number the owner persists and increments at every start, so it never
goes backwards across restarts and never depends on a wall clock being right
(a station two hours behind the vehicle, or a message stamped a day ahead,
cannot lock anyone out). :class:`Counter` is the older wall-clock timestamp
(MAVLink's unit and epoch), kept for tools without a data folder.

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

from corobot.shared.codec import bytes_of
from corobot.shared.errors import CorobotError
from corobot.shared.ratelog import RateGate

__all__ = [
    "KEY_BYTES",
    "TAG_BYTES",
    "COUNTER_BYTES",
    "HEADER_BYTES",
    "OVERHEAD_BYTES",
    "MARKER",
    "DOMAIN",
    "COUNTER_EPOCH_UNIX_S",
    "COUNTER_UNITS_PER_S",
    "COUNTER_MAX",
    "REASONS",
    "Sender",
    "AuthError",
    "Opened",
    "tag",
    "seal",
    "open_",
    "is_sealed",
    "peel",
    "as_bytes",
    "counter_at",
    "Counter",
    "Sealer",
    "ReplayGuard",
    "Verifier",
    "BootCounter",
    "binding",
    "hello_id",
    "NO_ID",
    "RUN_ID_BYTES",
    "HELLO",
    "HELLO_OVERHEAD_BYTES",
    "Refusals",
    "key_id",
    "check_key",
]

KEY_BYTES = 32
TAG_BYTES = 6
COUNTER_BYTES = 6
HEADER_BYTES = 1 + COUNTER_BYTES  # marker/sender + counter: what the tag covers besides the payload
OVERHEAD_BYTES = HEADER_BYTES + TAG_BYTES  # 13
MARKER = 0xE0
_SENDER_MASK = 0x0F
#: Domain separation: a tag made for anything else with the same key never verifies here.
DOMAIN = b"corobot/auth/v1\x00"
#: MAVLink 2 signing's timestamp: 10 us units since 2015-01-01 00:00:00 UTC.
COUNTER_EPOCH_UNIX_S = 1420070400
COUNTER_UNITS_PER_S = 100_000
COUNTER_MAX = 2 ** (8 * COUNTER_BYTES) - 1

REASONS = ("forged", "replayed", "unkeyed", "malformed", "other-run", "future")
#: A binding: run id (4 bytes) || nonce (4 bytes); all zero means "no binding" (the original format).
RUN_ID_BYTES = 4
NO_ID = bytes(RUN_ID_BYTES)
HELLO = 0x10  # byte 0: this envelope carries a 4-byte id after the counter
HELLO_OVERHEAD_BYTES = OVERHEAD_BYTES + RUN_ID_BYTES  # 17
DOMAIN_RUN = b"corobot/auth/v2\x00"
#: A counter's boot may run at most this far ahead of the newest one accepted (the future window).
MAX_BOOT_JUMP = 1000


class Sender(enum.IntEnum):
    """Who sealed a message (byte 0's low 5 bits). Append-only, like the codec's tables."""

    VEHICLE = 1
    TOPSIDE = 2  # the operator station
    COMMAND = 3  # ``corobot command``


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
    hello: bytes | None = None  # the 4-byte id a hello envelope carries (None: a compact one)


def check_key(key: Any) -> bytes:
    """``key`` as bytes if it is a 32-byte mission key; ValueError otherwise."""
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(
            f"a mission key is {KEY_BYTES} bytes, got "
            f"{len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}"
        )
    return bytes(key)


def key_id(key: bytes) -> str:
    """8 hex digits naming a key (not revealing it), for logs: both ends should show the same."""
    return hashlib.sha256(b"corobot/key-id\x00" + check_key(key)).hexdigest()[:8]


def _header(sender: int, counter: int, hello: bytes | None = None) -> bytes:
    if not 1 <= int(sender) <= _SENDER_MASK:
        raise ValueError(f"sender id must be in 1..{_SENDER_MASK}, got {sender}")
    if not 0 <= counter <= COUNTER_MAX:
        raise ValueError(f"counter must be in 0..2**48-1, got {counter}")
    if hello is not None and len(hello) != RUN_ID_BYTES:
        raise ValueError(f"a hello id is {RUN_ID_BYTES} bytes, got {len(hello)}")
    first = MARKER | int(sender) | (HELLO if hello is not None else 0)
    return bytes((first,)) + counter.to_bytes(COUNTER_BYTES, "big") + (bytes(hello) if hello is not None else b"")


def binding(run: bytes = NO_ID, nonce: bytes = NO_ID) -> bytes:
    """The 8 bytes a tag binds without sending them: run id || nonce (ValueError if not 4 bytes each)."""
    if len(run) != RUN_ID_BYTES or len(nonce) != RUN_ID_BYTES:
        raise ValueError(f"a run id and a nonce are {RUN_ID_BYTES} bytes each")
    return bytes(run) + bytes(nonce)


def _mac(key: bytes, bound: bytes, header: bytes, payload: bytes) -> bytes:
    head = DOMAIN if bound == bytes(2 * RUN_ID_BYTES) else DOMAIN_RUN + bound
    return hmac.new(check_key(key), head + header + payload, hashlib.sha256).digest()[:TAG_BYTES]


def tag(
    key: bytes, sender: int, counter: int, payload: bytes, *, bound: bytes = bytes(8), hello: bytes | None = None
) -> bytes:
    """The 6-byte tag of (sender, counter, payload) under ``key``, binding ``bound`` (:func:`binding`)."""
    return _mac(key, bytes(bound), _header(sender, counter, hello), bytes(payload))


def seal(
    key: bytes, sender: int, counter: int, payload: bytes, *, bound: bytes = bytes(8), hello: bytes | None = None
) -> bytes:
    """The sealed message: 13 bytes of envelope (17 with a ``hello`` id), then ``payload`` unchanged."""
    payload = bytes(payload)
    header = _header(sender, counter, hello)
    return header + _mac(key, bytes(bound), header, payload) + payload


def as_bytes(data: Any) -> bytes:
    """bytes of bytes-like or ``zenoh.ZBytes`` data; AuthError('malformed') for anything else."""
    raw = bytes_of(data)
    if raw is None:
        raise AuthError("malformed", f"expected bytes, got {type(data).__name__}")
    return raw


def _split(raw: bytes) -> tuple[int, int, bytes, bytes]:
    """(sender, counter, tag, payload) of envelope-shaped bytes; AuthError unkeyed/malformed otherwise."""
    sender, counter, _hello, header_len, got, payload = _split_full(raw)
    return sender, counter, got, payload


def _split_full(raw: bytes) -> tuple[int, int, bytes | None, int, bytes, bytes]:
    """(sender, counter, hello id or None, header length, tag, payload); AuthError unkeyed/malformed."""
    if not raw:
        raise AuthError("malformed", "empty payload (0 bytes)")
    first = raw[0]
    if 0x90 <= first <= 0x9F or first in (0xDC, 0xDD):
        raise AuthError("unkeyed", "a plain codec message without an authentication envelope")
    if first & ~(_SENDER_MASK | HELLO) & 0xFF != MARKER or first & _SENDER_MASK == 0:
        raise AuthError("malformed", f"not an authentication envelope (first byte 0x{first:02x})")
    hello = bool(first & HELLO)
    header_len = HEADER_BYTES + (RUN_ID_BYTES if hello else 0)
    if len(raw) <= header_len + TAG_BYTES:
        raise AuthError(
            "malformed", f"{len(raw)} bytes: shorter than the {header_len + TAG_BYTES}-byte envelope plus a payload"
        )
    return (
        first & _SENDER_MASK,
        int.from_bytes(raw[1:HEADER_BYTES], "big"),
        bytes(raw[HEADER_BYTES:header_len]) if hello else None,
        header_len,
        raw[header_len : header_len + TAG_BYTES],
        raw[header_len + TAG_BYTES :],
    )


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


def hello_id(data: Any) -> bytes | None:
    """The id a hello envelope carries (unverified), None for a compact one; AuthError if not an envelope."""
    return _split_full(as_bytes(data))[2]


def open_(
    key: bytes,
    data: Any,
    *,
    allowed: Iterable[int] | None = None,
    bound: bytes = bytes(8),
    why: str = "wrong key, or altered",
) -> Opened:
    """Verify an envelope's tag (binding ``bound``) and return what it holds; AuthError otherwise.

    ``allowed``: the sender ids this receiver accepts; a genuine message from
    another sender (e.g. the vehicle's own message reflected back to it) is
    refused as ``replayed``. No replay check here: that is :class:`ReplayGuard`.
    ``why``: what a tag that does not verify likely means, for the refusal's detail.
    """
    raw = as_bytes(data)
    sender, counter, hello, header_len, got, payload = _split_full(raw)
    want = _mac(key, bytes(bound), raw[:header_len], payload)
    if not hmac.compare_digest(got, want):
        raise AuthError("forged", f"tag does not verify (claims {_sender_name(sender)}; {why})")
    if allowed is not None and sender not in set(allowed):
        raise AuthError(
            "replayed", f"genuine message sealed by {_sender_name(sender)}, which does not send here (reflected back?)"
        )
    return Opened(sender, counter, payload, hello)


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


BOOT_SHIFT = 32
BOOT_MAX = COUNTER_MAX >> BOOT_SHIFT  # 65535 starts


class BootCounter:
    """``boot << 32 | ms since this start`` (monotonic ``clock`` in seconds), ``max(last + 1, now)``.

    ``boot``: the owner's persisted start number, incremented at every start (shared/secure_port.RunState),
    so counters of a later start are above every counter of an earlier one (as long as a start lasts less
    than 2**32 ms, 49 days) whatever any wall clock says. ``floor``: never issue anything at or below it
    (a block handed to ``corobot command``, :meth:`reserve`).
    """

    def __init__(self, boot: int, clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 <= int(boot) <= BOOT_MAX:
            raise ValueError(f"boot must be in 0..{BOOT_MAX}, got {boot}")
        self.boot = int(boot)
        self._clock = clock
        self._t0 = clock()
        self._last = (self.boot << BOOT_SHIFT) - 1

    def _now(self) -> int:
        ms = int(max(0.0, self._clock() - self._t0) * 1000)
        return (self.boot << BOOT_SHIFT) + min(ms, (1 << BOOT_SHIFT) - 1)

    def next(self) -> int:
        value = max(self._last + 1, self._now())
        if value > COUNTER_MAX:
            raise OverflowError("authentication counter exhausted")
        self._last = value
        return value

    def reserve(self, n: int) -> int:
        """The first of ``n`` counters nobody else will get from this counter (for another sender's use)."""
        first = self.next()
        self._last = first + int(n) - 1
        return first


class Sealer:
    """Seals outgoing payloads as one sender with one key (``counter``: a :class:`Counter` or :class:`BootCounter`)."""

    def __init__(self, key: bytes, sender: int, clock: Callable[[], float] = time.time, counter: Any = None) -> None:
        self.key = check_key(key)
        self.sender = Sender(sender)
        self.counter = counter if counter is not None else Counter(clock)

    def seal(self, payload: bytes, *, bound: bytes = bytes(8), hello: bytes | None = None) -> bytes:
        return seal(self.key, self.sender, self.counter.next(), payload, bound=bound, hello=hello)


@dataclass
class _Window:
    floor: int = -1  # every counter <= floor is refused
    seen: set[int] = field(default_factory=set)


class ReplayGuard:
    """Per sender, accepts each counter once, within a window of the last ``window`` accepted counters.

    ``max_age_s``: refuse counters that many seconds older than the receiver's
    clock (``now_counter`` given to :meth:`check`); None disables the check.
    """

    def __init__(
        self, window: int = 256, max_age_s: float | None = 3600.0, floors: dict[int, int] | None = None
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.max_age = None if max_age_s is None else int(max_age_s * COUNTER_UNITS_PER_S)
        # floors: per sender, the newest counter a previous run of this receiver accepted
        # (:meth:`newest`); everything up to it is refused, so a restart forgets no replay
        self._senders: dict[int, _Window] = {int(s): _Window(floor=int(c)) for s, c in (floors or {}).items()}

    def forget(self) -> None:
        """Forget every sender and floor, as a new guard would (a sender that starts again from scratch)."""
        self._senders = {}

    def newest(self) -> dict[int, int]:
        """Per sender, the newest counter accepted (or the floor it started from): what to keep across a restart."""
        return {s: max(w.seen, default=w.floor) for s, w in self._senders.items()}

    def check(self, sender: int, counter: int, now_counter: int | None = None) -> None:
        """Record ``counter`` from ``sender`` as seen; AuthError("replayed") if seen before or too old."""
        w = self._senders.setdefault(int(sender), _Window())
        if self.max_age is not None and now_counter is not None and counter < now_counter - self.max_age:
            raise AuthError(
                "replayed",
                f"counter {(now_counter - counter) / COUNTER_UNITS_PER_S:.0f} s older "
                f"than this receiver's clock (a recording, or clocks far apart?)",
            )
        newest = max(w.seen, default=w.floor)
        if newest >= 0 and (counter >> BOOT_SHIFT) > (newest >> BOOT_SHIFT) + MAX_BOOT_JUMP:
            raise AuthError(
                "future",
                f"counter of start {counter >> BOOT_SHIFT} of {_sender_name(sender)}, more "
                f"than {MAX_BOOT_JUMP} starts past the newest accepted "
                f"({newest >> BOOT_SHIFT}): refused, and the window kept where it was",
            )
        if counter <= w.floor:
            raise AuthError(
                "replayed",
                f"counter older than the replay window of {_sender_name(sender)} "
                f"({(w.floor - counter) / COUNTER_UNITS_PER_S:.3f} s before it)",
            )
        if counter in w.seen:
            raise AuthError("replayed", f"counter already accepted from {_sender_name(sender)}")
        w.seen.add(counter)
        if len(w.seen) > self.window:
            oldest = min(w.seen)
            w.seen.discard(oldest)
            w.floor = oldest


class Verifier:
    """A receiver's whole check: tag, allowed senders, replays. ``open(data) -> payload bytes`` or AuthError."""

    def __init__(
        self,
        key: bytes,
        allowed: Iterable[int],
        *,
        guard: ReplayGuard | None = None,
        clock: Callable[[], float] | None = time.time,
    ) -> None:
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
