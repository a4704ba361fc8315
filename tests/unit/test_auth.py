"""shared/auth.py and shared/keyfile.py: the envelope, its tag, replays, key files.

The oracle for every tag is computed here by hand with ``hmac.new(...)`` over
the layout the module documents, never with the module's own helpers.
"""

import hashlib
import hmac
import os
import stat
import struct

import pytest

from corobot.shared import auth
from corobot.shared.auth import AuthError, ReplayGuard, Sender, Verifier
from corobot.shared.codec import encode
from corobot.shared.errors import ConfigError
from corobot.shared.keyfile import load_key_file, write_key_file
from corobot.shared.messages import CommandKind, Label, OperatorCommand

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
LABEL = encode(Label(mission_id="m", image_id=7, interesting=True, operator="oracle", stamp_s=1.5))
ABORT = encode(OperatorCommand(mission_id="m", command_id=9, stamp_s=2.0, command=CommandKind.ABORT))


def oracle_seal(key, sender, counter, payload):
    header = bytes([0xE0 | sender]) + counter.to_bytes(6, "big")
    tag = hmac.new(key, b"corobot/auth/v1\x00" + header + payload, hashlib.sha256).digest()[:6]
    return header + tag + payload


def reason(fn, *args, **kw):
    with pytest.raises(AuthError) as info:
        fn(*args, **kw)
    return info.value.reason


def test_layout_and_tag_match_the_hand_computed_oracle():
    counter = 0x0123456789AB
    sealed = auth.seal(KEY, Sender.TOPSIDE, counter, LABEL)
    assert sealed == oracle_seal(KEY, 2, counter, LABEL)
    assert len(sealed) - len(LABEL) == auth.OVERHEAD_BYTES == 13
    assert sealed[0] == 0xE2 and sealed[1:7] == bytes.fromhex("0123456789ab") and sealed[13:] == LABEL
    opened = auth.open_(KEY, sealed)
    assert (opened.sender, opened.counter, opened.payload) == (2, counter, LABEL)


def test_known_answer_vector():
    # key 00..1f, sender 1 (vehicle), counter 1, payload b"corobot": fixed forever (a format change breaks it)
    header = b"\xe1" + (1).to_bytes(6, "big")
    want = hmac.new(KEY, b"corobot/auth/v1\x00" + header + b"corobot", hashlib.sha256).digest()[:6]
    sealed = auth.seal(KEY, Sender.VEHICLE, 1, b"corobot")
    assert sealed[7:13] == want
    assert sealed.hex() == "e1000000000001" + want.hex() + b"corobot".hex()
    assert sealed.hex() == "e1000000000001" + "c074d4f9cbde" + "636f726f626f74"


def flip(data, index, bit=0):
    b = bytearray(data)
    b[index] ^= 1 << bit
    return bytes(b)


@pytest.mark.parametrize(
    "tamper",
    [
        lambda s: oracle_seal(OTHER, 2, 5, LABEL),  # wrong key
        lambda s: flip(s, 13 + len(LABEL) // 2),  # a bit of the payload
        lambda s: flip(s, len(s) - 1, 7),  # the last payload bit
        lambda s: flip(s, 9),  # a bit of the tag
        lambda s: flip(s, 6),  # a bit of the counter
        lambda s: flip(s, 0, 1),  # the sender id (2 -> 0: malformed; see below)
        lambda s: bytes([0xE3]) + s[1:],  # claims another sender
        lambda s: s[:7] + bytes(6) + s[13:],  # a zero tag
    ],
    ids=["wrong-key", "payload-bit", "last-bit", "tag-bit", "counter-bit", "sender-bit", "sender", "zero-tag"],
)
def test_forgeries_are_refused(tamper):
    sealed = auth.seal(KEY, Sender.TOPSIDE, 5, LABEL)
    bad = tamper(sealed)
    assert bad != sealed
    assert reason(auth.open_, KEY, bad) in ("forged", "malformed")
    if bad[0] & 0x1F:  # still a well-formed envelope: then it is a forgery
        assert reason(auth.open_, KEY, bad) == "forged"


def test_unkeyed_and_malformed():
    assert reason(auth.open_, KEY, LABEL) == "unkeyed"  # a plain codec message
    assert reason(auth.open_, KEY, ABORT) == "unkeyed"
    for junk in (b"", b"\x00", b"\xe2", b"\xe2" + bytes(12), b"\xe0" + bytes(20), b"\xc1abc", os.urandom(3)[:0]):
        assert reason(auth.open_, KEY, junk) == "malformed", junk
    assert reason(auth.open_, KEY, 12345) == "malformed"
    assert reason(auth.open_, KEY, "text") == "malformed"
    assert not auth.is_sealed(LABEL) and auth.is_sealed(auth.seal(KEY, 1, 0, LABEL))
    assert auth.peel(auth.seal(KEY, 1, 0, LABEL)) == LABEL


def test_sender_not_allowed_here_is_refused():
    own = auth.seal(KEY, Sender.VEHICLE, 5, LABEL)  # the vehicle's own message, reflected back to it
    assert reason(auth.open_, KEY, own, allowed={Sender.TOPSIDE, Sender.COMMAND}) == "replayed"


def test_replayed_bytes_are_refused_once_accepted():
    v = Verifier(KEY, {Sender.TOPSIDE}, clock=None)
    sealed = auth.seal(KEY, Sender.TOPSIDE, 1000, ABORT)
    assert v.open(sealed) == ABORT
    assert reason(v.open, sealed) == "replayed"
    assert reason(v.open, sealed) == "replayed"


def test_reordered_within_the_window_accepted_once_each():
    v = Verifier(KEY, {Sender.TOPSIDE}, guard=ReplayGuard(window=8), clock=None)
    msgs = [auth.seal(KEY, Sender.TOPSIDE, c, LABEL) for c in range(100, 108)]
    order = [3, 0, 7, 1, 6, 2, 5, 4]  # a priority queue let later ones overtake
    for i in order:
        assert v.open(msgs[i]) == LABEL
    for i in order:
        assert reason(v.open, msgs[i]) == "replayed"


def test_older_than_the_window_is_refused():
    guard = ReplayGuard(window=4, max_age_s=None)
    for c in (10, 20, 30, 40, 50):  # 10 falls out of the window: floor becomes 10
        guard.check(2, c)
    assert reason(guard.check, 2, 5) == "replayed"  # older than the window, never seen
    assert reason(guard.check, 2, 10) == "replayed"
    guard.check(2, 15)  # unseen and inside the window: accepted once
    assert reason(guard.check, 2, 15) == "replayed"
    guard.check(1, 5)  # windows are per sender


def test_stale_counter_refused_by_age():
    guard = ReplayGuard(max_age_s=60.0)
    now = auth.counter_at(2_000_000_000.0)
    guard.check(2, now - 59 * auth.COUNTER_UNITS_PER_S, now)
    assert reason(guard.check, 2, now - 61 * auth.COUNTER_UNITS_PER_S, now) == "replayed"


def test_forgery_does_not_poison_the_window():
    v = Verifier(KEY, {Sender.TOPSIDE}, clock=None)
    forged = oracle_seal(OTHER, 2, 500, LABEL)
    assert reason(v.open, forged) == "forged"
    assert v.open(auth.seal(KEY, Sender.TOPSIDE, 500, LABEL)) == LABEL  # the same counter, genuine


def test_counter_is_monotonic_even_when_the_clock_goes_back():
    times = iter([1_700_000_000.0, 1_700_000_000.0, 1_600_000_000.0, 1_700_000_001.0])
    c = auth.Counter(lambda: next(times))
    values = [c.next() for _ in range(4)]
    assert values[0] == (1_700_000_000 - 1_420_070_400) * 100_000
    assert values[1] == values[0] + 1 and values[2] == values[0] + 2
    assert values[3] == values[0] + 100_000
    assert auth.counter_at(0) == 0 and auth.counter_at(1e12) == auth.COUNTER_MAX


def test_sealer_round_trip_through_a_verifier():
    s = auth.Sealer(KEY, Sender.VEHICLE)
    v = Verifier(KEY, {Sender.VEHICLE})
    for _ in range(3):
        assert v.open(s.seal(LABEL)) == LABEL


def test_refusals_rate_limit_per_reason():
    r = auth.Refusals(every_s=60)
    assert r.count("forged", 0.0) and not r.count("forged", 30.0) and r.count("replayed", 30.0)
    assert r.count("forged", 61.0)
    assert r.counts["forged"] == 3 and r.total == 4 and "forged=3" in r.summary()


def test_key_id_and_bad_keys():
    assert auth.key_id(KEY) == hashlib.sha256(b"corobot/key-id\x00" + KEY).hexdigest()[:8]
    with pytest.raises(ValueError):
        auth.seal(b"short", 1, 0, LABEL)
    with pytest.raises(ValueError):
        auth.seal(KEY, 0, 0, LABEL)
    with pytest.raises(ValueError):
        auth.seal(KEY, 1, 2**48, LABEL)


def test_key_file_round_trip_mode_and_no_overwrite(tmp_path):
    path = tmp_path / "mission.key"
    key = write_key_file(path)
    assert len(key) == 32 and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text() == key.hex() + "\n"
    assert load_key_file(path) == key
    with pytest.raises(ConfigError, match="exists"):
        write_key_file(path)
    assert load_key_file(path) == key
    path.chmod(0o644)
    key2 = write_key_file(path, force=True)
    assert key2 != key and load_key_file(path) == key2 and stat.S_IMODE(path.stat().st_mode) == 0o600


def test_key_file_errors_name_the_flag(tmp_path):
    with pytest.raises(ConfigError, match=r"^--key: mission key file .* not found"):
        load_key_file(tmp_path / "none.key")
    p = tmp_path / "bad.key"
    p.write_text("abc\n")
    p.chmod(0o600)
    with pytest.raises(ConfigError, match=r"^--key: .*64 hex digits"):
        load_key_file(p)
    p.write_text(KEY.hex())
    p.chmod(0o644)
    with pytest.raises(ConfigError, match=r"chmod 600"):
        load_key_file(p)


def test_overhead_is_13_bytes_for_every_size():
    for n in (1, 25, 300, 65536):
        assert len(auth.seal(KEY, 1, 0, bytes(n))) == n + 13
    assert struct.calcsize(">B6s6s") == auth.OVERHEAD_BYTES


def test_the_relay_carries_sealed_bytes_unchanged_and_counts_them():
    from corobot.link.presets import DEFAULT_QUEUES, preset
    from corobot.link.relay_core import RelayCore
    from corobot.shared import topics

    up, down = preset("lan")
    core = RelayCore(up, down, DEFAULT_QUEUES, mission_id="m")
    sealed = auth.seal(KEY, Sender.TOPSIDE, 42, LABEL)
    accepted = core.offer("topside", topics.topside_out("m", "label"), sealed, 0.0)
    assert accepted and accepted.n_bytes == len(LABEL) + 13
    forged = auth.seal(OTHER, Sender.TOPSIDE, 43, LABEL)  # the relay has no key: it carries it, the vehicle refuses
    assert core.offer("topside", topics.topside_out("m", "label"), forged, 0.0)
    assert not core.offer("topside", topics.topside_out("m", "label"), sealed[:13] + b"\xc1", 0.0)  # bad inside
    delivered = [o.payload for o in core.advance(1.0) if hasattr(o, "payload") and o.key.endswith("/label")]
    assert delivered == [sealed, forged]


def test_replays_stay_refused_across_a_receiver_restart(tmp_path):
    """Genuine bytes accepted before a restart are refused after it: the replay memory is on disk."""
    from corobot.shared.keyfile import ReplayMemory

    key = bytes(range(32))
    path = tmp_path / "replay.json"
    sealer = auth.Sealer(key, auth.Sender.TOPSIDE)
    recorded = [sealer.seal(b"label %d" % i) for i in range(5)]
    memory = ReplayMemory(path)
    before = auth.Verifier(key, {auth.Sender.TOPSIDE}, guard=memory.guard)
    for data in recorded:
        before.open(data)
        memory.save()
    again = ReplayMemory(path)  # the receiver restarts
    after = auth.Verifier(key, {auth.Sender.TOPSIDE}, guard=again.guard)
    for data in recorded:
        with pytest.raises(auth.AuthError, match="replay"):
            after.open(data)
    assert after.open(sealer.seal(b"fresh")) == b"fresh"  # and new messages still get through


def test_an_unreadable_replay_memory_starts_empty_and_says_why(tmp_path):
    from corobot.shared.keyfile import ReplayMemory

    path = tmp_path / "replay.json"
    path.write_text("{torn")
    memory = ReplayMemory(path)
    assert "unreadable replay memory" in memory.problem and memory.guard.newest() == {}
