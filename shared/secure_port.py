"""The one authenticated Zenoh edge of the vehicle, the operator station and ``corobot command``.

Theory of operation
-------------------
Every message between the two sides is sealed (``shared/auth.py``) with the
mission key, a counter and a *binding* it does not send: the **run id** R
(4 random bytes the station picks at its first start and keeps in
``<data>/run.json``) and the **vehicle nonce** V (4 random bytes the vehicle
picks at its first start, likewise kept). A recording of an earlier run was
bound to another R (and, with a fresh vehicle data folder, another V), so it
never verifies here, whatever its age and whatever the clocks say.

How each side learns what it does not know, in hello envelopes (+4 bytes):

* the vehicle, until it knows R, sends only its heartbeats, each a hello
  carrying V and bound to (0, V); everything else it holds back (bounded)
  and sends once it knows R;
* the station, until it has heard a vehicle hello, holds back what it sends
  (the newest of each kind: nobody could verify it); then, until it has
  verified a message bound to (R, V), sends every message as a hello carrying
  R and bound to (R, V-it-heard-last). Bound to
  the vehicle's own V, that hello cannot be a recording from before V
  existed: the vehicle takes R from the first one that verifies (its
  "pin", persisted) and from then on both sides send compact 13-byte
  envelopes bound to (R, V);
* ``corobot command`` asks the station (a Zenoh query on the topside
  network, ``topics.topside_run``) with a random challenge; the answer,
  sealed and bound to (R, challenge), gives R, V and a block of counters the
  station will never use itself.

A vehicle hello's payload is not delivered (it may be a recording: only
bound to V); a station hello bound to another V, or carrying an R other than
the pinned one, is refused with a one-line reason. Restarting either side
keeps its run.json: same R, same V, a higher boot number, so compact
envelopes flow at once. A new run is a deliberate act: a fresh station data
folder (new R) and a fresh vehicle data folder (new V); a vehicle still
pinned to another run says so and is refused by the new station, never
silently re-pinned.

Counters are :class:`shared.auth.BootCounter` (persisted boot number, then
milliseconds of a monotonic clock): no wall clock enters, so skew between
the hosts changes nothing. The replay guard (``shared/keyfile.ReplayMemory``)
accepts each counter once per sender and keeps its newest across restarts;
a counter more than ``auth.MAX_BOOT_JUMP`` starts ahead is refused, so one
bad message cannot move the window out of reach.

:class:`Edge` is the pure core (no Zenoh; ``clock`` injected for the
counters and the rate limit of its log lines); :class:`SecurePort` is the
Zenoh shell: its subscriber callbacks only copy into a
:class:`shared.inbox.BoundedInbox`, and the owner's loop thread drains it
with :meth:`SecurePort.receive`, where every payload is verified.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from corobot.shared import auth
from corobot.shared.errors import ConfigError
from corobot.shared.inbox import BoundedInbox
from corobot.shared.keyfile import ReplayMemory

log = logging.getLogger("corobot.auth")

__all__ = [
    "RunState",
    "Edge",
    "trust_line",
    "REFUSAL_HINTS",
    "SecurePort",
    "run_query_reply",
    "open_run_reply",
    "RunInfo",
    "HOLD_MAX",
    "COMMAND_BLOCK",
    "format_id",
]

HOLD_MAX = 64  # messages the vehicle holds back until it knows the run
COMMAND_BLOCK = 1 << 20  # counters handed to one ``corobot command``
_SEEN_NONCES_MAX = 64


#: What each refusal reason means to the person at the console, and what to do about it.
REFUSAL_HINTS = {
    "forged": "sealed with another key or altered: someone without this mission's key, or a wrong key file",
    "replayed": "copies of messages already accepted (a replay; harmless, nothing obeyed)",
    "unkeyed": "not sealed at all: a sender started without --key, or an attacker",
    "malformed": "not a corobot message",
    "other-run": "sealed for another run of this mission: a recording, or a vehicle still pinned to an earlier "
    "run (give a new run fresh --data folders on both sides)",
    "future": f"counters more than {auth.MAX_BOOT_JUMP} starts ahead of the newest accepted: a forgery, or a "
    "sender whose run.json was copied from elsewhere",
}


def trust_line(state: str, refused: dict[str, int], problem: str = "") -> str:
    """One line for the console: why labels may not flow (the handshake), then what was refused and why."""
    first = {
        "insecure": "not authenticated (--insecure): anyone on either network can label or command",
        "waiting": "waiting for the vehicle's first heartbeat: nothing the station sends can be verified yet",
        "unbound": "vehicle heard, not yet bound to this run: labels go out as hellos until it answers",
        "bound": "authenticated: vehicle bound to this run",
    }.get(state, state)
    parts = [first]
    if problem:
        parts.append(problem)
    if refused:
        worst = max(refused, key=lambda r: (refused[r], r))
        parts.append(
            f"refused {sum(refused.values())} ({', '.join(f'{r} {n}' for r, n in refused.items())}); "
            f"most {worst}: {REFUSAL_HINTS.get(worst, worst)}"
        )
    return "; ".join(parts)


def format_id(b: bytes | None) -> str:
    return b.hex() if b else "none"


def _random_id() -> bytes:
    while True:
        b = secrets.token_bytes(auth.RUN_ID_BYTES)
        if b != auth.NO_ID:
            return b


@dataclass
class RunState:
    """What one side keeps in ``run.json``: the run id, the vehicle nonce, its start number, hello floors.

    Station: ``run`` its own, ``nonce`` the vehicle's it heard last. Vehicle: ``nonce`` its own, ``run``
    the one it pinned (None until then). ``hello_floors``: station only, per vehicle nonce (hex) the
    newest hello counter accepted (a replayed hello of an old nonce cannot take the binding back).
    """

    run: bytes | None = None
    nonce: bytes | None = None
    boot: int = 0
    hello_floors: dict[str, int] = field(default_factory=dict)
    path: Path | None = None
    problem: str = ""

    @classmethod
    def load(cls, path: str | os.PathLike | None) -> "RunState":
        st = cls(path=Path(path) if path is not None else None)
        if st.path is None or not st.path.exists():
            return st
        try:
            d = json.loads(st.path.read_text())
            st.run = bytes.fromhex(d["run"]) if d.get("run") else None
            st.nonce = bytes.fromhex(d["nonce"]) if d.get("nonce") else None
            st.boot = int(d.get("boot", 0))
            st.hello_floors = {str(k): int(v) for k, v in dict(d.get("hello_floors", {})).items()}
            for b in (st.run, st.nonce):
                if b is not None and len(b) != auth.RUN_ID_BYTES:
                    raise ValueError(f"ids are {auth.RUN_ID_BYTES} bytes")
            if not 0 <= st.boot < auth.BOOT_MAX:
                raise ValueError(f"boot {st.boot} out of range")
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
            # refuse to guess: a new run id would silently split this mission in two
            raise ValueError(
                f"{st.path}: unreadable run state ({exc}); fix or remove it (removing starts a new run)"
            ) from None
        return st

    def save(self) -> None:
        if self.path is None:
            return
        floors = dict(list(self.hello_floors.items())[-_SEEN_NONCES_MAX:])
        text = json.dumps(
            {
                "run": format_id(self.run) if self.run else None,
                "nonce": format_id(self.nonce) if self.nonce else None,
                "boot": self.boot,
                "hello_floors": floors,
            }
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)


@dataclass(frozen=True, slots=True)
class RunInfo:
    """What ``corobot command`` learns from the station: run id, vehicle nonce, first counter of its block."""

    run: bytes
    nonce: bytes
    counter_base: int


class _BlockCounter:
    def __init__(self, base: int, size: int = COMMAND_BLOCK) -> None:
        self._next, self._end = int(base), int(base) + int(size)

    def next(self) -> int:
        if self._next >= self._end:
            raise OverflowError("this command's block of counters is used up; run it again")
        v, self._next = self._next, self._next + 1
        return v


class Edge:
    """The pure core of one side's secure edge: ``seal`` outgoing, ``open`` incoming, with the run binding.

    ``role``: "vehicle", "station" or "command". ``key`` None is the explicit insecure mode (plain codec
    bytes out; plain or sealed-unverified in). ``run_path`` / ``replay_path``: the side's run.json and
    replay.json (None: memory only). ``run_info``: for "command", what the station told it. ``join_run``:
    station only, adopt this run id at first start instead of a new random one (to view a recording of it).
    """

    SENDERS = {"vehicle": auth.Sender.VEHICLE, "station": auth.Sender.TOPSIDE, "command": auth.Sender.COMMAND}
    ACCEPTS = {
        "vehicle": {auth.Sender.TOPSIDE, auth.Sender.COMMAND},
        "station": {auth.Sender.VEHICLE},
        "command": {auth.Sender.VEHICLE},
    }

    def __init__(
        self,
        key: bytes | None,
        role: str,
        *,
        run_path=None,
        replay_path=None,
        clock: Callable[[], float] = time.monotonic,
        run_info: RunInfo | None = None,
        join_run: RunState | None = None,
        log_every_s: float = 60.0,
    ) -> None:
        if role not in self.SENDERS:
            raise ValueError(f"role must be one of {sorted(self.SENDERS)}, got {role!r}")
        self.key = auth.check_key(key) if key is not None else None
        self.role = role
        self.me = self.SENDERS[role]
        self.clock = clock
        self.refusals = auth.Refusals(log_every_s)
        self.hellos = 0  # vehicle hellos heard (station) / station hellos taken (vehicle)
        self.held_dropped = 0
        self._held: deque[tuple[str, bytes]] = deque()
        self._released: list[tuple[str, bytes]] = []
        self.confirmed = False  # station: a message bound to (R, V) verified since this start
        self._last_said: dict[str, float] = {}
        self.log_every_s = float(log_every_s)
        if role == "command":
            if key is not None and run_info is None:
                raise ValueError("a command edge needs the station's RunInfo")
            self.state = RunState(run=run_info.run if run_info else None, nonce=run_info.nonce if run_info else None)
            self._replay = ReplayMemory(None)
            counter: Any = _BlockCounter(run_info.counter_base) if run_info else auth.Counter()
        else:
            first_start = run_path is None or not Path(run_path).exists()
            try:
                self.state = RunState.load(run_path)
            except ValueError as exc:
                raise ConfigError("--data", str(exc)) from None
            if role == "station" and self.state.run is None:
                self.state.run = join_run.run if join_run is not None and join_run.run else _random_id()
                if join_run is not None and join_run.nonce:
                    self.state.nonce = join_run.nonce
            if role == "vehicle" and self.state.nonce is None:
                self.state.nonce = _random_id()
            self.state.boot += 1
            try:
                self.state.save()
            except OSError as exc:  # the start number must be kept, or counters would repeat after a restart
                raise ConfigError("--data", f"cannot write {self.state.path}: {exc.strerror or exc}") from None
            self._replay = ReplayMemory(replay_path)
            if first_start and self._replay.guard.newest():
                # floors from a data folder of before runs existed (wall-clock counters): another run's, and far
                # above this run's counters; kept, they would refuse everything
                log.warning(
                    "%s: replay memory without a run.json (made before runs existed): cleared for this new run",
                    replay_path,
                )
                self._replay.guard.forget()
            counter = auth.BootCounter(self.state.boot, clock)
        self.counter = counter
        self._sealer = auth.Sealer(self.key, self.me, counter=counter) if self.key is not None else None
        self.guard = self._replay.guard

    # -- what this side knows ------------------------------------------------------------------
    @property
    def run(self) -> bytes | None:
        return self.state.run

    @property
    def nonce(self) -> bytes | None:
        return self.state.nonce

    @property
    def authenticated(self) -> bool:
        return self.key is not None

    def _bound(self) -> bytes:
        return auth.binding(self.state.run or auth.NO_ID, self.state.nonce or auth.NO_ID)

    def status(self) -> str:
        """One line for logs and the console: the run, and whether the other side is bound to it yet."""
        if self.key is None:
            return "insecure (no mission key)"
        if self.role == "vehicle":
            return (
                f"run {format_id(self.run)}, vehicle nonce {format_id(self.nonce)}"
                if self.run
                else f"waiting for the station's hello (vehicle nonce {format_id(self.nonce)}, "
                f"{len(self._held)} messages held)"
            )
        return f"run {format_id(self.run)}, vehicle nonce {format_id(self.nonce)}" + (
            "" if self.role != "station" or self.confirmed else ", vehicle not yet bound to this run"
        )

    def problem(self) -> str:
        return self._replay.problem

    def trust(self) -> dict[str, Any]:
        """JSON-able, for the console's link panel: the run, the handshake's state, refusals by reason, and
        one line a person can act on (the worst thing first). Cheap: called on every loop of the station.

        ``state``: ``insecure``, ``waiting`` (vehicle: for the station's hello; station: for the vehicle's
        first heartbeat), ``unbound`` (station: vehicle heard, not yet bound to this run) or ``bound``.
        There is no clock skew to show: no wall clock enters a counter (shared/auth.py BootCounter), so a
        vehicle clock hours off changes nothing here (docs/security.md)."""
        if self.key is None:
            state = "insecure"
        elif self.role == "vehicle":
            state = "bound" if self.run else "waiting"
        elif self.role == "station":
            state = "waiting" if self.nonce is None else "bound" if self.confirmed else "unbound"
        else:
            state = "bound" if self.run else "waiting"
        refused = {r: n for r, n in self.refusals.counts.items() if n}
        return {
            "state": state,
            "run": format_id(self.run) if self.run else None,
            "vehicle_nonce": format_id(self.nonce) if self.nonce else None,
            "status": self.status(),
            "refused": refused,
            "refused_total": sum(refused.values()),
            "problem": self.problem(),
            "line": trust_line(state, refused, self.problem()),
        }

    # -- sending -------------------------------------------------------------------------------
    def seal(self, key_expr: str, payload: bytes, *, hello_ok: bool = False) -> bytes | None:
        """The bytes to publish for ``payload`` on ``key_expr``, or None if held back (vehicle, run unknown).

        ``hello_ok`` (vehicle): this message may go out as a hello before the run is known (heartbeats).
        """
        if self._sealer is None:
            return bytes(payload)
        if self.role == "vehicle" and self.state.run is None:
            if hello_ok:
                assert self.state.nonce is not None, "a vehicle edge draws its nonce at start"
                return self._sealer.seal(
                    payload, bound=auth.binding(auth.NO_ID, self.state.nonce), hello=self.state.nonce
                )
            if len(self._held) >= HOLD_MAX:
                self._held.popleft()
                self.held_dropped += 1
            self._held.append((key_expr, bytes(payload)))
            return None
        if self.role == "station" and self.state.nonce is None:
            # nobody could verify it yet (no vehicle nonce to bind): hold the newest of each kind until a hello
            self._held = deque((k, p) for k, p in self._held if k != key_expr)
            self._held.append((key_expr, bytes(payload)))
            return None
        if self.role == "station" and not self.confirmed:
            return self._sealer.seal(payload, bound=self._bound(), hello=self.state.run)
        return self._sealer.seal(payload, bound=self._bound())

    def take_released(self) -> list[tuple[str, bytes]]:
        """(key expr, sealed bytes) of held-back messages now sealed (vehicle, once it learned the run)."""
        out, self._released = self._released, []
        return out

    # -- receiving -----------------------------------------------------------------------------
    def open(self, key_expr: str, data: Any) -> bytes | None:
        """The verified codec bytes of ``data``, or None: refused (counted, logged at most once a minute per
        reason), or a hello that carries no payload for this side. Never raises."""
        try:
            raw = auth.as_bytes(data)
            if self.key is None:
                return auth.peel(raw) if auth.is_sealed(raw) else raw
            return self._open(raw)
        except auth.AuthError as exc:
            self._refused(key_expr, exc)
            return None
        except Exception as exc:  # noqa: BLE001 - nothing received may raise out of a receive path
            self._refused(key_expr, auth.AuthError("malformed", f"could not be handled: {type(exc).__name__}: {exc}"))
            return None

    def _open(self, raw: bytes) -> bytes | None:
        assert self.key is not None, "open() verifies only with a key"
        hello = auth.hello_id(raw)
        accepts = self.ACCEPTS[self.role]
        if self.role == "station":
            if hello is not None:
                self._vehicle_hello(raw, hello)
                return None
            if self.state.nonce is None:
                raise auth.AuthError(
                    "other-run",
                    "a vehicle message before any vehicle hello: the vehicle is "
                    "still on another run (start it with a fresh --data for this "
                    "run), or the key differs",
                )
            opened = auth.open_(
                self.key,
                raw,
                allowed=accepts,
                bound=self._bound(),
                why=f"wrong key, or not of this run ({format_id(self.run)}): a recording of an "
                f"earlier run, or a vehicle still on another run",
            )
            self.guard.check(opened.sender, opened.counter)
            self._saved()
            if not self.confirmed:
                self.confirmed = True
                log.info(
                    "the vehicle (nonce %s) is bound to run %s: compact envelopes from now on",
                    format_id(self.state.nonce),
                    format_id(self.run),
                )
            return opened.payload
        if self.role == "vehicle":
            if hello is not None:
                assert self.state.nonce is not None, "a vehicle edge draws its nonce at start"
                opened = auth.open_(
                    self.key,
                    raw,
                    allowed=accepts,
                    bound=auth.binding(hello, self.state.nonce),
                    why="wrong key, or bound to another vehicle nonce: a recording of an earlier "
                    "run, or a station that last heard another vehicle",
                )
                if self.state.run is not None and hello != self.state.run:
                    raise auth.AuthError(
                        "other-run",
                        f"genuine station hello for run {format_id(hello)}, but this "
                        f"vehicle is on run {format_id(self.state.run)} (its --data): "
                        f"a new run needs a fresh vehicle --data, or give the "
                        f"station back that run's data folder",
                    )
                self.guard.check(opened.sender, opened.counter)
                if self.state.run is None:
                    self._pin(hello)
                self._saved()
                return opened.payload
            if self.state.run is None:
                raise auth.AuthError(
                    "other-run",
                    "no run yet: waiting for the station's hello, so nothing else "
                    "can be verified (a recording of an earlier run?)",
                )
        opened = auth.open_(
            self.key,
            raw,
            allowed=accepts,
            bound=self._bound(),
            why=f"wrong key, or not of this run ({format_id(self.run)}): a recording of an earlier run?",
        )
        self.guard.check(opened.sender, opened.counter)
        self._saved()
        return opened.payload

    def _vehicle_hello(self, raw: bytes, nonce: bytes) -> None:
        assert self.key is not None and self._sealer is not None, "only a keyed edge verifies hellos"
        opened = auth.open_(
            self.key,
            raw,
            allowed=self.ACCEPTS["station"],
            bound=auth.binding(auth.NO_ID, nonce),
            why="wrong key, or altered",
        )
        floor = self.state.hello_floors.get(nonce.hex(), -1)
        if opened.counter <= floor:
            raise auth.AuthError(
                "replayed", f"vehicle hello (nonce {nonce.hex()}) not newer than the last one heard with that nonce"
            )
        self.state.hello_floors.pop(nonce.hex(), None)
        self.state.hello_floors[nonce.hex()] = opened.counter
        self.hellos += 1
        if nonce != self.state.nonce:
            if self.state.nonce is None:
                log.info("vehicle hello (nonce %s): answering with run %s", nonce.hex(), format_id(self.run))
            else:
                log.warning(
                    "a vehicle with nonce %s says hello (was %s): a vehicle with a fresh data folder, or "
                    "a recording; answering it with run %s",
                    nonce.hex(),
                    format_id(self.state.nonce),
                    format_id(self.run),
                )
            self.state.nonce = nonce
            self.confirmed = False
            self._replay.guard.forget()  # a new vehicle start from scratch: its counters begin again
        self._persist()
        while self._held:  # what waited for a vehicle to bind to goes out now, as hellos bound to it
            key_expr, payload = self._held.popleft()
            self._released.append((key_expr, self._sealer.seal(payload, bound=self._bound(), hello=self.state.run)))
        return None  # a hello's payload is not delivered: bound only to V, it may be a recording

    def _pin(self, run: bytes) -> None:
        assert self._sealer is not None, "only a keyed edge learns the run from a hello"
        self.state.run = run
        self._persist()
        self.hellos += 1
        log.info(
            "run %s: learned from the station's hello; %d held messages go out now", format_id(run), len(self._held)
        )
        while self._held:
            key_expr, payload = self._held.popleft()
            self._released.append((key_expr, self._sealer.seal(payload, bound=self._bound())))

    def _persist(self) -> None:
        try:
            self.state.save()
        except OSError as exc:  # a full disk must not stop the mission: the state still holds in memory
            self._say("run-save", f"cannot save the run state: {exc}")

    def _saved(self) -> None:
        try:
            self._replay.save()
        except OSError as exc:  # a full disk must not stop the mission: the guard still holds in memory
            self._say("replay-save", f"cannot save the replay memory: {exc}")

    def _refused(self, key_expr: str, exc: auth.AuthError) -> None:
        if self.refusals.count(exc.reason, self.clock()):
            log.warning("refused a message on %s: %s (refused so far: %s)", key_expr, exc, self.refusals.summary())

    def _say(self, what: str, text: str) -> None:
        now = self.clock()
        if now - self._last_said.get(what, -float("inf")) >= self.log_every_s:
            self._last_said[what] = now
            log.warning("%s", text)

    # -- the station's answer to corobot command -----------------------------------------------
    def answer_run_query(self, challenge: bytes) -> bytes:
        """Station: the sealed answer to a run query with this 4-byte challenge (RunInfo for the command)."""
        if self.key is None or self.role != "station":
            raise ValueError("only a keyed station answers run queries")
        if len(challenge) != auth.RUN_ID_BYTES:
            raise auth.AuthError("malformed", f"a run query's challenge is {auth.RUN_ID_BYTES} bytes")
        assert self.state.run is not None, "a station edge has its run from start"
        base = self.counter.reserve(COMMAND_BLOCK)
        body = (self.state.nonce or auth.NO_ID) + base.to_bytes(auth.COUNTER_BYTES, "big")
        return auth.seal(
            self.key,
            self.me,
            self.counter.next(),
            body,
            bound=auth.binding(self.state.run, challenge),
            hello=self.state.run,
        )


def run_query_reply(edge: Edge, challenge: Any) -> bytes:
    return edge.answer_run_query(auth.as_bytes(challenge))


def open_run_reply(key: bytes, challenge: bytes, data: Any) -> RunInfo:
    """``corobot command``: the RunInfo in the station's answer; AuthError if it does not verify."""
    raw = auth.as_bytes(data)
    run = auth.hello_id(raw)
    if run is None:
        raise auth.AuthError("malformed", "a run answer is a hello envelope")
    opened = auth.open_(
        key,
        raw,
        allowed={auth.Sender.TOPSIDE},
        bound=auth.binding(run, challenge),
        why="wrong key, or not an answer to this query",
    )
    body = opened.payload
    if len(body) != auth.RUN_ID_BYTES + auth.COUNTER_BYTES:
        raise auth.AuthError("malformed", f"a run answer holds {auth.RUN_ID_BYTES + auth.COUNTER_BYTES} bytes")
    return RunInfo(
        run=run, nonce=body[: auth.RUN_ID_BYTES], counter_base=int.from_bytes(body[auth.RUN_ID_BYTES :], "big")
    )


class SecurePort:
    """Zenoh shell around an :class:`Edge`: bounded inbox from the callbacks, verification on the loop thread.

    ``subscribe``: key expressions to listen on. ``publish(key_expr, payload, hello_ok=...)`` seals and puts
    (a held-back message goes out later, from :meth:`flush`, called by :meth:`receive`).
    """

    def __init__(
        self,
        session: Any,
        edge: Edge,
        subscribe: Iterable[str],
        *,
        inbox: BoundedInbox | None = None,
        queryable: str | None = None,
    ) -> None:
        self.session = session
        self.edge = edge
        self.inbox = inbox or BoundedInbox()
        self.callback_errors = 0
        self._publishers: dict[str, Any] = {}
        self._subscribers = [session.declare_subscriber(k, self._on_sample) for k in subscribe]
        self._queryable = (
            session.declare_queryable(queryable, self._on_query)
            if queryable is not None and edge.key is not None and edge.role == "station"
            else None
        )
        self.queries = BoundedInbox(64, 64 << 10) if self._queryable is not None else None

    def _on_sample(self, sample: Any) -> None:
        try:  # Zenoh's thread: copy out and hand over; no logging here (a flood would log one line per sample)
            payload = sample.payload.to_bytes()
            self.inbox.put((str(sample.key_expr), payload), len(payload))
        except Exception:  # noqa: BLE001 - never out of a Zenoh callback
            self.callback_errors += 1

    def _on_query(self, query: Any) -> None:
        try:
            challenge = query.payload.to_bytes() if query.payload is not None else b""
            assert self.queries is not None, "a queryable is declared with its inbox"
            self.queries.put((query, challenge), len(challenge))
        except Exception:  # noqa: BLE001
            self.callback_errors += 1

    def _answer_queries(self) -> None:
        while self.queries is not None and self.queries.qsize():
            query, challenge = self.queries.get_nowait()
            try:
                query.reply(query.key_expr, self.edge.answer_run_query(challenge))
            except Exception as exc:  # noqa: BLE001 - a bad query costs only its asker
                self.edge._refused(
                    str(getattr(query, "key_expr", "run query")),
                    exc if isinstance(exc, auth.AuthError) else auth.AuthError("malformed", str(exc)),
                )
            finally:
                try:
                    query.drop()
                except Exception:  # noqa: BLE001
                    pass

    def publish(self, key_expr: str, payload: bytes, *, hello_ok: bool = False) -> bool:
        """Seal and put; False if held back until the run is known (vehicle)."""
        data = self.edge.seal(key_expr, payload, hello_ok=hello_ok)
        if data is None:
            return False
        self._put(key_expr, data)
        return True

    def _put(self, key_expr: str, data: bytes) -> None:
        pub = self._publishers.get(key_expr)
        if pub is None:
            pub = self._publishers[key_expr] = self.session.declare_publisher(key_expr)
        pub.put(data)

    def flush(self) -> None:
        for key_expr, data in self.edge.take_released():
            self._put(key_expr, data)

    def receive(self, timeout_s: float = 0.0) -> list[tuple[str, bytes]]:
        """(key expr, verified codec bytes) of everything that arrived, waiting up to ``timeout_s`` for the first."""
        self._answer_queries()
        out: list[tuple[str, bytes]] = []
        try:
            item = self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except Exception:  # noqa: BLE001 - queue.Empty
            item = None
        while item is not None:
            key_expr, payload = item
            data = self.edge.open(key_expr, payload)
            if data is not None:
                out.append((key_expr, data))
            try:
                item = self.inbox.get_nowait()
            except Exception:  # noqa: BLE001
                item = None
        self.flush()
        return out

    def close(self) -> None:
        for s in self._subscribers + ([self._queryable] if self._queryable is not None else []):
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._subscribers = []
        self._queryable = None
        for p in self._publishers.values():
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._publishers = {}


class LinkFilter:
    """A keyed relay's check before airtime: drop what no receiver would accept, so forgeries cost no airtime.

    The relay (or a split link's side) holds the mission key but is no party to the run: it learns the
    binding the way an eavesdropper with the key would, from what passes (a vehicle hello carries V and
    verifies under the key alone; a station hello carries R and verifies bound to a V heard), or from the
    station's answer to a run query (:meth:`learn`). Until it knows the run, compact envelopes are dropped
    (``fail_open=False``, the default: no receiver accepts one then either -- the vehicle takes only hellos
    until it knows the run, the station only hellos until it heard one; a relay restarted mid-run asks the
    station at once) or passed unchecked (``fail_open=True``, for a side that cannot ask the station). No
    replay check here (the receivers' guards do it), so a replayed genuine message still costs its airtime.
    """

    def __init__(self, key: bytes, nonces: int = 4, fail_open: bool = False) -> None:
        self.key = auth.check_key(key)
        self.fail_open = bool(fail_open)
        self.run: bytes | None = None
        self.nonces: deque[bytes] = deque(maxlen=nonces)
        self.passed = 0
        self.dropped: dict[str, int] = {}

    def learn(self, info: RunInfo) -> None:
        self.run = info.run
        if info.nonce != auth.NO_ID and info.nonce not in self.nonces:
            self.nonces.append(info.nonce)

    @property
    def knows_run(self) -> bool:
        return self.run is not None and bool(self.nonces)

    def _drop(self, reason: str) -> bool:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        return False

    def admit(self, data: Any) -> bool:
        """Whether ``data`` could be accepted by its receiver (counted in ``passed`` / ``dropped``)."""
        try:
            raw = auth.as_bytes(data)
            hello = auth.hello_id(raw)
        except auth.AuthError as exc:
            return self._drop(exc.reason)
        sender = raw[0] & 0x0F
        if hello is not None and sender == auth.Sender.VEHICLE:
            candidates = [auth.binding(auth.NO_ID, hello)]
        elif hello is not None:
            if not self.nonces:
                return self._drop("run unknown")  # no receiver could verify it either: no vehicle heard yet
            candidates = [auth.binding(hello, v) for v in self.nonces]
        elif not self.knows_run:
            if not self.fail_open:
                return self._drop("run unknown")
            self.passed += 1
            return True  # cannot tell yet: the receiver decides
        else:
            assert self.run is not None, "knows_run"
            candidates = [auth.binding(self.run, v) for v in self.nonces]
        for bound in candidates:
            try:
                auth.open_(self.key, raw, bound=bound)
            except auth.AuthError:
                continue
            if hello is not None and sender == auth.Sender.VEHICLE:
                if hello not in self.nonces:  # a vehicle's hello again is still its nonce, never a run id
                    self.nonces.append(hello)
            elif hello is not None:
                self.run = hello
            self.passed += 1
            return True
        return self._drop("forged")


def query_run(session: Any, mission_id: str, key: bytes, timeout_s: float = 5.0) -> RunInfo | None:
    """Ask the station on ``session``'s network for the run (a fresh challenge each try); None if none answered.

    Used by ``corobot command`` and by a keyed relay / topside split side (:class:`LinkFilter`).
    """
    from corobot.shared import topics

    deadline = time.monotonic() + timeout_s
    while True:
        challenge = secrets.token_bytes(auth.RUN_ID_BYTES)
        try:
            replies = session.get(
                topics.topside_run(mission_id),
                payload=challenge,
                timeout=max(0.1, min(2.0, deadline - time.monotonic())),
            )
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    return open_run_reply(key, challenge, reply.ok.payload.to_bytes())
                except auth.AuthError as exc:
                    log.warning("ignored a run answer: %s", exc)
        except Exception as exc:  # noqa: BLE001 - a session closing, no route yet: try again
            log.debug("run query: %s", exc)
        if time.monotonic() + 0.2 >= deadline:
            return None
        time.sleep(0.2)


def teach_filter(session_of: Callable[[], Any], mission_id: str, flt: LinkFilter, period_s: float = 5.0) -> None:
    """Until ``flt`` knows the run, ask the station every ``period_s`` (run it in a daemon thread)."""
    while not flt.knows_run:
        session = session_of()
        if session is None:
            return
        info = query_run(session, mission_id, flt.key, timeout_s=2.0)
        if info is not None and info.nonce != auth.NO_ID:
            flt.learn(info)
            log.info("run %s (vehicle nonce %s) learned from the station", info.run.hex(), info.nonce.hex())
            return
        time.sleep(period_s)
