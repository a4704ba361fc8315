"""shared/secure_port.Edge, the pure core of every side's secure edge: runs, hellos, restarts, re-runs, skew.

Two or three edges talk by handing each other bytes, with fake monotonic clocks; no Zenoh. The oracles: the
envelope sizes the protocol documents, and run A's own recorded bytes replayed into run B.
"""

from __future__ import annotations

import time

import pytest

from corobot.shared import auth
from corobot.shared.codec import decode, encode
from corobot.shared.messages import CommandKind, Heartbeat, Label, OperatorCommand
from corobot.shared.secure_port import COMMAND_BLOCK, Edge, RunState, format_id, open_run_reply

KEY = bytes(range(32))
M = "secport"


class FakeClock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def hb(seq=0, node="vehicle"):
    return encode(Heartbeat(mission_id=M, node=node, stamp_s=float(seq), seq=seq))


def label(image_id, interesting=True):
    return encode(Label(mission_id=M, image_id=image_id, interesting=interesting, operator="oracle", stamp_s=1.0))


def command(cid, kind=CommandKind.PAUSE):
    return encode(OperatorCommand(mission_id=M, command_id=cid, stamp_s=1.0, command=kind))


class Run:
    """A vehicle and a station, each with its own data folder, passing sealed bytes; ``tape`` records them."""

    def __init__(self, root, clock=None, vclock=None):
        self.root = root
        self.sclock = clock or FakeClock()
        self.vclock = vclock or FakeClock()
        self.tape: list[tuple[str, bytes]] = []  # (to, sealed bytes) as they crossed
        self.start_station()
        self.start_vehicle()

    def start_station(self):
        d = self.root / "topside"
        self.station = Edge(KEY, "station", run_path=d / "run.json", replay_path=d / "replay.json", clock=self.sclock)

    def start_vehicle(self):
        d = self.root / "vehicle"
        self.vehicle = Edge(KEY, "vehicle", run_path=d / "run.json", replay_path=d / "replay.json", clock=self.vclock)

    def v_send(self, payload, hello_ok=False):
        """What reaches the station of one vehicle message (and what it released), decoded or None each."""
        out = []
        sealed = self.vehicle.seal("v", payload, hello_ok=hello_ok)
        for data in ([sealed] if sealed is not None else []) + [d for _k, d in self.vehicle.take_released()]:
            self.tape.append(("station", data))
            got = self.station.open("s", data)
            out.append(decode(got) if got is not None else None)
        self.vclock.t += 0.5
        return out

    def s_send(self, payload):
        sealed = self.station.seal("s", payload)
        self.tape.append(("vehicle", sealed))
        got = self.vehicle.open("v", sealed)
        released = [d for _k, d in self.vehicle.take_released()]
        for data in released:
            self.tape.append(("station", data))
            self.station.open("s", data)
        self.sclock.t += 0.5
        return decode(got) if got is not None else None

    def handshake(self):
        assert self.v_send(hb(0), hello_ok=True) == [None]  # a hello: learned, payload not delivered
        assert self.s_send(hb(0, "topside")) is not None  # a hello bound to the vehicle's nonce: pinned
        assert self.v_send(hb(1), hello_ok=True)[0] is not None  # compact now, and the station is bound
        assert self.station.confirmed and self.vehicle.run == self.station.run


def test_handshake_then_compact_13_byte_envelopes(tmp_path):
    r = Run(tmp_path)
    held = r.vehicle.seal("v/label_request", label(1))  # a non-heartbeat before the run is known: held
    assert held is None and r.vehicle.status().startswith("waiting for the station's hello")
    first = r.vehicle.seal("v/hb", hb(0), hello_ok=True)
    assert len(first) - len(hb(0)) == auth.HELLO_OVERHEAD_BYTES == 17
    assert r.station.open("s", first) is None and r.station.nonce == r.vehicle.nonce
    answer = r.station.seal("s/hb", hb(0, "topside"))
    assert len(answer) - len(hb(0, "topside")) == 17 and auth.hello_id(answer) == r.station.run
    assert decode(r.vehicle.open("v", answer)).node == "topside"
    ((key_expr, released),) = r.vehicle.take_released()  # the held message goes out once the run is known
    assert key_expr == "v/label_request" and len(released) - len(label(1)) == auth.OVERHEAD_BYTES == 13
    assert decode(r.station.open("s", released)).image_id == 1 and r.station.confirmed
    assert len(r.station.seal("s/label", label(1))) - len(label(1)) == 13
    assert RunState.load(tmp_path / "vehicle" / "run.json").run == r.station.run  # the pin is kept


def test_restarts_keep_the_run_compact_at_once_and_old_bytes_stay_refused(tmp_path):
    r = Run(tmp_path)
    r.handshake()
    for i in range(5):
        assert r.s_send(label(i)) is not None
        assert r.v_send(hb(2 + i))[0] is not None
    run, nonce, tape = r.station.run, r.vehicle.nonce, list(r.tape)
    r.start_station()
    r.start_vehicle()
    assert (r.station.run, r.vehicle.nonce, r.vehicle.run) == (run, nonce, run)
    assert r.station.state.boot == 2 and r.vehicle.state.boot == 2
    # the vehicle is pinned: its first message after the restart is compact and binds the station again
    assert r.v_send(label(50))[0] is not None and r.station.confirmed
    assert r.s_send(label(51)) is not None
    accepted = sum(1 for to, data in tape if (r.station if to == "station" else r.vehicle).open("x", data))
    assert accepted == 0  # what crossed before the restarts is refused after them (replay memory)


def run_a_then_b(tmp_path, n_each):
    a = Run(tmp_path / "a")
    a.handshake()
    for i in range(n_each):
        a.s_send(label(i, i % 2 == 0) if i % 3 else command(1000 + i))
        a.v_send(hb(10 + i) if i % 2 else label(i))
    b = Run(tmp_path / "b")  # the same mission and key, fresh data folders: a new run
    return a, b


def test_re_run_replays_are_refused_before_and_after_the_new_handshake(tmp_path):
    """Run A's recorded sealed messages (418 of them, both directions) replayed into run B: none accepted."""
    a, b = run_a_then_b(tmp_path, 207)
    a.s_send(command(4242, CommandKind.RESUME))  # 3 handshake + 2 x 207 + 1 = 418 recorded
    tape = a.tape
    assert len(tape) == 418 and a.station.run != b.station.run
    before = [to for to, data in tape if (b.station if to == "station" else b.vehicle).open("x", data) is not None]
    assert before == []  # nothing: B's station has heard no vehicle, B's vehicle knows no run
    # an attacker replays A's hellos first: B's vehicle takes no run from them (bound to A's vehicle nonce)
    assert b.vehicle.run is None
    b.handshake()
    after = [to for to, data in tape if (b.station if to == "station" else b.vehicle).open("x", data) is not None]
    assert after == []
    assert b.s_send(label(1)) is not None and b.v_send(label(2))[0] is not None  # B's own traffic still flows
    refused = b.station.refusals.total + b.vehicle.refusals.total
    assert refused >= 2 * 418 - 2  # every replay counted (A's vehicle hellos are heard, never delivered)


def test_a_replayed_vehicle_hello_cannot_take_the_binding_for_good(tmp_path):
    a, b = run_a_then_b(tmp_path, 3)
    a_hello = next(data for to, data in a.tape if to == "station" and auth.hello_id(data) is not None)
    assert b.v_send(hb(0), hello_ok=True) == [None]
    assert b.station.open("x", a_hello) is None and b.station.nonce == a.vehicle.nonce  # taken for a moment
    assert b.s_send(hb(0, "topside")) is None  # bound to A's vehicle: B's vehicle refuses it
    assert b.v_send(hb(1), hello_ok=True) == [None]  # B's vehicle says hello again ...
    assert b.station.open("x", a_hello) is None and b.station.nonce == b.vehicle.nonce  # ... the replay, once only
    assert b.s_send(hb(1, "topside")) is not None and b.vehicle.run == b.station.run


def test_a_vehicle_still_on_another_run_says_why(tmp_path):
    r = Run(tmp_path)
    r.handshake()
    (tmp_path / "topside" / "run.json").unlink()  # a deliberate new run at the station only
    (tmp_path / "topside" / "replay.json").unlink()
    r.start_station()
    assert r.station.run != r.vehicle.run
    assert r.v_send(label(3)) == [None]
    assert r.station.refusals.counts["other-run"] == 1  # it never heard this vehicle's hello: another run
    r.station.state.nonce = r.vehicle.nonce  # even bound to the right vehicle, the run differs
    assert r.s_send(label(4)) is None
    assert r.vehicle.refusals.counts["other-run"] == 1


@pytest.mark.parametrize("skew_s", [2 * 3600.0, -2 * 3600.0, 86400.0])
def test_wall_clock_skew_changes_nothing(tmp_path, monkeypatch, skew_s):
    """The station's clock hours behind or ahead of the vehicle's (or a day ahead), across restarts: labels
    flow both ways. The edges read only their injected monotonic clocks; the wall clock is skewed too, to
    show that nothing reads it."""
    real = time.time
    monkeypatch.setattr(time, "time", lambda: real() + skew_s)
    r = Run(tmp_path, clock=FakeClock(1e5 + skew_s), vclock=FakeClock(1e5))
    r.handshake()
    assert r.s_send(label(1)) is not None
    monkeypatch.setattr(time, "time", real)
    r.start_station()
    r.start_vehicle()
    assert r.s_send(label(2)) is not None and r.v_send(label(3))[0] is not None


def test_a_counter_far_ahead_is_refused_without_moving_the_window(tmp_path):
    r = Run(tmp_path)
    r.handshake()
    bound = auth.binding(r.station.run, r.station.nonce)
    ahead = auth.seal(KEY, auth.Sender.TOPSIDE, auth.counter_at(time.time() + 86400), label(9), bound=bound)
    assert r.vehicle.open("v", ahead) is None and r.vehicle.refusals.counts["future"] == 1
    r.start_vehicle()  # and across a restart nothing is locked out
    assert r.s_send(label(10)) is not None


def test_corobot_command_learns_the_run_and_its_counters_from_the_station(tmp_path):
    r = Run(tmp_path)
    r.handshake()
    challenge = b"\x01\x02\x03\x04"
    answer = r.station.answer_run_query(challenge)
    with pytest.raises(auth.AuthError):
        open_run_reply(KEY, b"\x09\x09\x09\x09", answer)  # not the answer to this query
    info = open_run_reply(KEY, challenge, answer)
    assert (info.run, info.nonce) == (r.station.run, r.vehicle.nonce)
    cmd = Edge(KEY, "command", run_info=info)
    assert decode(r.vehicle.open("v", cmd.seal("c", command(1)))).command_id == 1
    ack = r.vehicle.seal("v/ack", hb(5))
    assert cmd.open("c", ack) is not None
    info2 = open_run_reply(KEY, challenge, r.station.answer_run_query(challenge))
    assert info2.counter_base >= info.counter_base + COMMAND_BLOCK  # the next command's counters are above
    cmd2 = Edge(KEY, "command", run_info=info2)
    assert decode(r.vehicle.open("v", cmd2.seal("c", command(2)))).command_id == 2
    assert r.s_send(label(7)) is not None  # the station's own counters skipped the blocks: still accepted


def test_insecure_edge_passes_plain_and_peels_sealed(tmp_path):
    e = Edge(None, "vehicle")
    assert e.seal("v", b"\x93abc") == b"\x93abc"
    assert e.open("v", auth.seal(KEY, 2, 1, b"\x93abc")) == b"\x93abc"


def test_link_filter_passes_the_handshake_and_the_run_and_drops_forgeries(tmp_path):
    from corobot.shared.secure_port import LinkFilter

    r = Run(tmp_path)
    f = LinkFilter(KEY)
    wrong = auth.seal(bytes(range(1, 33)), auth.Sender.TOPSIDE, 5, label(1))
    assert not f.admit(wrong) and not f.admit(label(1)) and not f.admit(b"\x00")  # forged, unkeyed, malformed
    v_hello = r.vehicle.seal("v", hb(0), hello_ok=True)
    v_hello_again = r.vehicle.seal("v", hb(1), hello_ok=True)  # the vehicle's next, before the station's answer
    assert f.admit(v_hello) and r.station.open("s", v_hello) is None
    s_hello = r.station.seal("s", hb(0, "topside"))
    assert f.admit(s_hello) and r.vehicle.open("v", s_hello) is not None
    assert f.knows_run and (f.run, list(f.nonces)) == (r.station.run, [r.vehicle.nonce])
    # the vehicle's next hello (sent before the station's reached it) crosses after the station's: its nonce
    # is still a nonce, never taken for the run (that dropped every compact message as forged)
    assert auth.hello_id(v_hello_again) == r.vehicle.nonce and f.admit(v_hello_again)
    assert (f.run, list(f.nonces)) == (r.station.run, [r.vehicle.nonce])
    for data in (r.vehicle.seal("v", label(2)), r.station.seal("s", label(3))):
        assert f.admit(data)
    other = Run(tmp_path / "other")  # an earlier run's genuine bytes, same key
    other.handshake()
    assert not f.admit(other.station.seal("s", label(4))) and not f.admit(other.vehicle.seal("v", label(5)))
    assert f.dropped == {"run unknown": 1, "unkeyed": 1, "malformed": 1, "forged": 2}
    late = LinkFilter(KEY)  # a relay restarted mid-run: nothing compact until the station told it the run
    assert not late.admit(r.station.seal("s", label(6)))
    late.learn(open_run_reply(KEY, b"abcd", r.station.answer_run_query(b"abcd")))
    assert late.admit(r.station.seal("s", label(7)))


def test_a_data_folder_from_before_runs_starts_a_run_with_an_empty_replay_memory(tmp_path):
    import json

    d = tmp_path / "vehicle"
    d.mkdir()
    (d / "replay.json").write_text(json.dumps({"2": auth.counter_at(time.time())}))  # the old wall-clock floors
    r = Run(tmp_path)
    r.handshake()
    assert r.s_send(label(1)) is not None


def test_the_vehicle_ports_inbox_is_bounded_and_verification_is_off_the_callback():
    """A flood into the Zenoh callback is tail-dropped and counted; nothing is verified on Zenoh's thread."""
    from corobot.shared.inbox import BoundedInbox
    from corobot.shared.secure_port import SecurePort

    class Stub:
        def declare_subscriber(self, key, cb):
            self.cb = cb
            return self

        def undeclare(self):
            pass

    class Sample:
        def __init__(self, data):
            self.key_expr, self.payload = "corobot/m/vehicle/in/label", self
            self._data = data

        def to_bytes(self):
            return self._data

    session = Stub()
    edge = Edge(KEY, "vehicle")
    port = SecurePort(session, edge, ["corobot/m/vehicle/in/**"], inbox=BoundedInbox(max_items=100))
    for i in range(10_000):
        session.cb(Sample(auth.seal(bytes(32), 2, i + 1, label(i))))
    assert port.inbox.qsize() == 100 and port.inbox.dropped == 9_900
    assert edge.refusals.total == 0  # not one verified in the callback
    assert port.receive() == [] and edge.refusals.total == 100 and port.inbox.qsize() == 0


def test_trust_says_the_handshakes_state_and_what_was_refused_by_reason(tmp_path):
    """Issue 17: the console's link panel (Edge.trust): the run, the handshake, refusals with a hint."""
    r = Run(tmp_path)
    t = r.station.trust()
    assert (t["state"], t["run"], t["vehicle_nonce"], t["refused"]) == ("waiting", format_id(r.station.run), None, {})
    assert t["line"].startswith("waiting for the vehicle's first heartbeat")
    assert r.vehicle.trust()["state"] == "waiting" and r.vehicle.trust()["run"] is None
    r.v_send(hb(0), hello_ok=True)
    assert r.station.trust()["state"] == "unbound" and r.station.trust()["vehicle_nonce"] == format_id(r.vehicle.nonce)
    r.handshake()
    t = r.station.trust()
    assert t["state"] == "bound" and t["line"] == "authenticated: vehicle bound to this run" and t["refused_total"] == 0
    assert r.vehicle.trust()["run"] == t["run"]
    forged = auth.seal(bytes(32), auth.Sender.VEHICLE, 5, label(1))
    for _ in range(3):
        assert r.station.open("s", forged) is None
    assert r.station.open("s", r.tape[-1][1]) is None  # the last vehicle message again: a replay
    assert r.station.open("s", label(2)) is None  # unsealed
    t = r.station.trust()
    assert t["refused"] == {"forged": 3, "replayed": 1, "unkeyed": 1} and t["refused_total"] == 5
    assert "refused 5 (forged 3, replayed 1, unkeyed 1); most forged: sealed with another key" in t["line"]
    assert Edge(None, "station").trust()["line"].startswith("not authenticated (--insecure)")
