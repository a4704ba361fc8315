"""Iridium SBD driver against its 9602/9603 emulator, in one process on a fake clock.

Oracles: the SBD checksum example of the ISU AT Command Reference ("hello" is
sent as 68 65 6c 6c 6f 02 14, read back by +SBDRB as 00 05 68 65 6c 6c 6f 02
14); the +SBDIX field order and MO status codes of the same reference; the
command sequences of Goby3's IridiumDriver state machine.
"""

from __future__ import annotations

import random

import pytest

from corobot.link.modems import DRIVERS
from corobot.link.modems.iridium import IridiumDriver, PackingError, pack, parse_sbdix, sbd_checksum, unpack
from corobot.link.presets import preset
from corobot.shared import auth
from corobot.shared.errors import ConfigError
from corobot.sim.modems import EMULATORS
from corobot.sim.modems.iridium import IridiumEmulator
from tests.unit.test_modem_micromodem import Bench, Side

UP, DOWN = preset("iridium-sbd")


def iridium_bench(
    *,
    vehicle_emulator: dict | None = None,
    topside_emulator: dict | None = None,
    vehicle_driver: dict | None = None,
    topside_driver: dict | None = None,
    **kwargs,
) -> Bench:
    up, down = kwargs.pop("channels", (UP, DOWN))
    a = Side(
        IridiumDriver(side="vehicle", tx=up, rx=down, **(vehicle_driver or {})),
        IridiumEmulator(side="vehicle", tx=up, rx=down, **(vehicle_emulator or {})),
    )
    b = Side(
        IridiumDriver(side="topside", tx=down, rx=up, **(topside_driver or {})),
        IridiumEmulator(side="topside", tx=down, rx=up, **(topside_emulator or {})),
    )
    bench = Bench(a, b, up, down, **kwargs)
    bench.start()
    bench.run_until(lambda: a.driver.ready(bench.now) and b.driver.ready(bench.now))
    return bench


# -- oracles ------------------------------------------------------------------------------------


def test_checksum_matches_the_reference_example():
    assert sbd_checksum(b"hello") == bytes.fromhex("0214")
    assert sbd_checksum(b"\xff" * 300) == (255 * 300 & 0xFFFF).to_bytes(2, "big")  # wraps at 16 bits


def test_emulator_reads_back_as_the_reference_shows():
    emulator = IridiumEmulator()
    emulator.feed(b"ATE0\r", 0.0)
    emulator.mt_buffer = b"hello"
    out = emulator.feed(b"AT+SBDRB\r", 0.0)
    assert out.to_port == bytes.fromhex("00056865 6c6c6f02 14".replace(" ", "")) + b"\r\nOK\r\n"
    emulator.mt_buffer = None
    assert emulator.feed(b"AT+SBDRB\r", 0.0).to_port == b"\0\0\0\0\r\nOK\r\n"  # empty: length and checksum 0


def test_emulator_write_binary_answers():
    emulator = IridiumEmulator()
    emulator.feed(b"ATE0\r", 0.0)
    assert emulator.feed(b"AT+SBDWB=5\r", 0.0).to_port == b"\r\nREADY\r\n"
    assert emulator.feed(bytes.fromhex("68656c6c6f0214"), 0.0).to_port == b"\r\n0\r\n\r\nOK\r\n"
    assert emulator.mo_buffer == b"hello"
    emulator.feed(b"AT+SBDWB=5\r", 1.0)
    assert emulator.feed(bytes.fromhex("68656c6c6f0215"), 1.0).to_port == b"\r\n2\r\n\r\nOK\r\n"  # checksum
    assert emulator.feed(b"AT+SBDWB=341\r", 2.0).to_port == b"\r\n3\r\n\r\nOK\r\n"  # MO max is 340
    assert emulator.feed(b"AT+SBDWB=0\r", 2.0).to_port == b"\r\n3\r\n\r\nOK\r\n"
    emulator.feed(b"AT+SBDWB=4\r", 3.0)
    emulator.feed(b"ab", 3.0)
    assert emulator.next_deadline() == 63.0
    assert emulator.tick(63.0).to_port == b"\r\n1\r\n"  # a write timeout has no OK
    assert emulator.feed(b"AT+FOO\r", 64.0).to_port == b"\r\nERROR\r\n"


def test_parse_sbdix_fields():
    assert parse_sbdix("+SBDIX: 0, 12, 1, 5, 87, 2") == (0, 12, 1, 5, 87, 2)
    for bad in ("+SBDIX: 0, 12, 1, 5, 87", "+SBDIX: a, 1, 1, 1, 1, 1", "+SBDIX 0,1,2,3,4,5", "+SBDIX: 0,1,2,3,4,-5"):
        with pytest.raises(ValueError):
            parse_sbdix(bad)


def test_packing_round_trip_and_errors():
    frames = [b"", b"\x00" * 3, bytes(range(200))]
    message = pack(frames)
    assert message[:2] == b"\x00\x00" and message[2:4] == b"\x00\x03" and len(message) == 6 + 203
    assert unpack(message) == frames
    for bad in (b"\x00", b"\x00\x05abc", message + b"\x01"):
        with pytest.raises(PackingError):
            unpack(bad)


# -- start-up -----------------------------------------------------------------------------------


def test_start_sequence_with_the_modems_echo():
    driver = IridiumDriver()
    written = [driver.start(0.0).to_port]
    answers = [b"AT\r\r\nOK\r\n", b"ATE0\r\r\nOK\r\n", b"\r\nOK\r\n", b"\r\nOK\r\n", b"\r\n0\r\n\r\nOK\r\n"]
    for answer in answers:
        assert not driver.ready(0.0)
        out = driver.feed(answer, 0.1)
        assert out.errors == []
        written.append(out.to_port)
    assert written == [b"AT\r", b"ATE0\r", b"AT&K0\r", b"AT+SBDMTA=1\r", b"AT+SBDD2\r", b""]
    assert driver.ready(0.1)


def test_silent_modem_is_asked_again_then_started_over():
    driver = IridiumDriver(command_timeout_s=3.0, command_tries=2)
    assert driver.start(0.0).to_port == b"AT\r"
    assert driver.tick(3.0).to_port == b"AT\r"
    out = driver.tick(6.0)
    assert any("starting over" in e for e in out.errors)
    assert out.to_port == b"AT\r"
    assert not driver.ready(6.0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"message_bytes": 341}, "iridium.message_bytes"),
        ({"frames_per_transmission": 0}, "iridium.frames_per_transmission"),
        ({"max_sessions": 0}, "iridium.max_sessions"),
        ({"mailbox_check_s": -1.0}, "iridium.mailbox_check_s"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        IridiumDriver(**kwargs)
    assert info.value.field == field


def test_message_size_follows_the_preset_direction():
    vehicle = IridiumDriver(side="vehicle", tx=UP, rx=DOWN)
    topside = IridiumDriver(side="topside", tx=DOWN, rx=UP)
    assert (vehicle.message_bytes, vehicle.frame_bytes) == (340, 338)  # MO limit
    assert (topside.message_bytes, topside.frame_bytes) == (270, 268)  # the vehicle's MT limit
    four = IridiumDriver(tx=UP, frames_per_transmission=4)
    assert four.frame_bytes == 340 // 4 - 2


# -- sessions -------------------------------------------------------------------------------------


def test_mo_round_trip_largest_frame():
    bench = iridium_bench()
    frame = bytes(range(256)) + bytes(82)  # 338 B: the largest one 340 B message carries
    assert len(frame) == bench.a.driver.frame_bytes
    bench.a.to_modem.clear()
    bench.send(bench.a, [frame])
    t0 = bench.now
    bench.run_until(lambda: bench.b.frames and bench.a.transmitted)
    assert bench.b.frames == [frame]
    wire = bytes(bench.a.to_modem)
    message = pack([frame])
    assert wire.startswith(b"AT+SBDWB=340\r" + message + sbd_checksum(message) + b"AT+SBDIX\r")
    assert wire.endswith(b"AT+SBDD0\r")  # the MO buffer emptied after the session
    # 8 s session set-up + 340 B at 2400 bps + the preset's 6 s to the far gateway, then the topside modem's
    # own mailbox session (8 s, no MO) after the ring alert: both ends are 9603s
    assert bench.now == pytest.approx(t0 + 8.0 + 340 * 8 / 2400 + 6.0 + 8.0, abs=1e-6)
    assert bench.a.errors == [] and bench.b.errors == []


def test_empty_and_several_frames_in_one_message():
    bench = iridium_bench(vehicle_driver={"frames_per_transmission": 3})
    frames = [b"", b"one", bytes(range(100))]
    bench.send(bench.a, frames)
    bench.run_until(lambda: len(bench.b.frames) == 3)
    assert bench.b.frames == frames
    assert bench.a.transmitted == 1


def test_mt_by_ring_alert_and_mailbox_read():
    bench = iridium_bench()
    bench.a.to_modem.clear()
    bench.send(bench.b, [b"label 17"])
    bench.run_until(lambda: bench.a.frames)
    assert bench.a.frames == [b"label 17"]
    wire = bytes(bench.a.to_modem)
    assert wire == b"AT+SBDIXA\rAT+SBDRB\r"  # the vehicle wrote nothing but the answer to the ring
    assert bench.a.errors == [] and bench.b.errors == []
    assert bench.a.emulator.mt_buffer == pack([b"label 17"])


def test_queued_mt_messages_are_all_fetched():
    bench = iridium_bench()
    for i in range(3):
        bench.send(bench.b, [b"msg%d" % i])
    bench.run_until(lambda: len(bench.a.frames) == 3)
    assert bench.a.frames == [b"msg0", b"msg1", b"msg2"]
    assert bench.a.errors == []


def test_mo_session_failures_retry_with_backoff():
    bench = iridium_bench(vehicle_emulator={"failures": (32, 18)})
    bench.send(bench.a, [b"telemetry"])
    t0 = bench.now
    bench.run_until(lambda: bench.a.transmitted)
    # two failed sessions of 8 s with back-offs of 5 and 10 s, then the good one: 8 s + the message's airtime
    assert bench.now == pytest.approx(t0 + 8 + 5 + 8 + 10 + 8 + len(pack([b"telemetry"])) * 8 / 2400, abs=1e-6)
    assert len(bench.a.errors) == 2
    assert "MO status 32: no network service; session 2 in 5 s" in bench.a.errors[0]
    assert "MO status 18: connection lost (RF drop); session 3 in 10 s" in bench.a.errors[1]
    assert bench.a.emulator.momsn == 1
    bench.run_until(lambda: bench.b.frames)
    assert bench.b.frames == [b"telemetry"]
    assert bench.a.transmitted == 1


def test_mo_given_up_after_max_sessions_then_ready_again():
    bench = iridium_bench(vehicle_emulator={"failures": (32, 32, 32)}, vehicle_driver={"max_sessions": 3})
    bench.send(bench.a, [b"doomed"])
    bench.run_until(lambda: bench.a.driver.ready(bench.now))
    assert any("giving up after 3 sessions (message dropped)" in e for e in bench.a.errors)
    assert bench.a.emulator.mo_buffer is None  # cleared, so no later session sends it
    assert bench.a.transmitted == 0
    bench.send(bench.a, [b"next"])
    bench.run_until(lambda: bench.b.frames)
    assert bench.b.frames == [b"next"]


def test_periodic_mailbox_check_without_ring_alerts():
    bench = iridium_bench(vehicle_driver={"mailbox_check_s": 60.0})
    bench.a.emulator.ring_alerts = False  # e.g. ring alerts not provisioned at the gateway
    start = bench.now
    bench.send(bench.b, [b"quiet"])
    bench.run_until(lambda: bench.a.frames)
    assert bench.a.frames == [b"quiet"]
    assert bench.now >= start + 60.0 - 1e-9
    assert b"AT+SBDIX\r" in bytes(bench.a.to_modem)


def test_sealed_payload_bytes_pass_unchanged():
    key = bytes(range(32))
    sealed = auth.seal(key, int(auth.Sender.VEHICLE), 987654321, b"\x92\x05status")
    bench = iridium_bench()
    bench.send(bench.a, [sealed])
    bench.run_until(lambda: bench.b.frames)
    assert bench.b.frames == [sealed]
    assert auth.open_(key, bench.b.frames[0]).payload == b"\x92\x05status"


def test_any_chunking_gives_the_same_result():
    bench = iridium_bench(chunks=random.Random(11))
    bench.send(bench.a, [bytes(range(200))])
    bench.send(bench.b, [bytes(range(100, 250))])
    bench.run_until(lambda: bench.a.frames and bench.b.frames)
    assert bench.b.frames == [bytes(range(200))] and bench.a.frames == [bytes(range(100, 250))]
    assert bench.a.errors == [] and bench.b.errors == []


# -- what the driver must survive -----------------------------------------------------------------


def ready_driver(**kwargs) -> IridiumDriver:
    driver = IridiumDriver(**kwargs)
    driver.start(0.0)
    for answer in (b"\r\nOK\r\n",) * 4 + (b"\r\n0\r\n\r\nOK\r\n",):
        driver.feed(answer, 0.0)
    assert driver.ready(0.0)
    return driver


def read_mt(driver: IridiumDriver, sbdrb_answer: bytes):
    """Ring -> SBDIXA -> SBDRB, the read answered with ``sbdrb_answer``."""
    assert driver.feed(b"\r\nSBDRING\r\n", 1.0).to_port == b"AT+SBDIXA\r"
    out = driver.feed(b"\r\n+SBDIX: 0, 0, 1, 1, 9, 0\r\n\r\nOK\r\n", 9.0)
    assert out.to_port == b"AT+SBDRB\r"
    return driver.feed(sbdrb_answer, 9.1)


def test_mt_with_a_bad_checksum_is_a_counted_drop():
    driver = ready_driver()
    message = pack([b"hello"])
    out = read_mt(driver, len(message).to_bytes(2, "big") + message + b"\x00\x00" + b"\r\nOK\r\n")
    assert out.frames == []
    assert out.errors == ["iridium: MT message of 7 B failed its checksum: dropped"]
    assert driver.ready(9.1)


def test_mt_that_is_not_packed_frames_is_a_counted_drop():
    driver = ready_driver()
    message = b"\x00\x09abc"
    out = read_mt(driver, len(message).to_bytes(2, "big") + message + sbd_checksum(message) + b"\r\nOK\r\n")
    assert out.frames == [] and len(out.errors) == 1 and "not packed frames" in out.errors[0]


def test_mt_read_survives_one_byte_at_a_time():
    driver = ready_driver()
    message = pack([b"abc", b"defg"])
    answer = len(message).to_bytes(2, "big") + message + sbd_checksum(message) + b"\r\nOK\r\n"
    frames, errors = [], []
    read_mt(driver, b"")
    for i in range(len(answer)):
        out = driver.feed(answer[i : i + 1], 9.2)
        frames += out.frames
        errors += out.errors
    assert frames == [b"abc", b"defg"] and errors == []


def test_garbage_and_malformed_lines_never_raise():
    driver = ready_driver()
    rng = random.Random(5)
    errors = 0
    for _ in range(300):
        out = driver.feed(bytes(rng.randrange(256) for _ in range(rng.randint(1, 30))), 2.0)
        errors += len(out.errors)
        driver.tick(2.0)
    assert errors > 0
    driver.feed(b"\r\n", 3.0)  # ends whatever partial line the garbage left
    out = driver.feed(b"\r\n+SBDIX: 0, 1\r\nHELLO\r\n", 3.0)
    assert len(out.errors) == 2


def test_emulator_never_raises_on_garbage():
    emulator = IridiumEmulator()
    rng = random.Random(9)
    for i in range(300):
        emulator.feed(bytes(rng.randrange(256) for _ in range(rng.randint(1, 40))), float(i))
        emulator.tick(float(i))
    emulator.tick(10_000.0)  # any binary write the garbage began has timed out
    assert emulator.feed(b"\rAT\r", 10_000.0).to_port.endswith(b"\r\nOK\r\n")


def test_gateway_drops_messages_above_the_mt_limit():
    emulator = IridiumEmulator(rx=DOWN)  # the vehicle's modem: MT up to 270 B
    emulator.feed(b"ATE0\rAT+SBDMTA=1\r", 0.0)
    assert emulator.from_water(b"x" * 271, 1.0).to_port == b""
    assert emulator.dropped_at_gateway == 1
    assert emulator.from_water(b"x" * 270, 1.0).to_port == b"\r\nSBDRING\r\n"


def test_registered_by_name():
    assert DRIVERS["iridium"](side="topside", tx=DOWN, rx=UP).message_bytes == 270
    assert isinstance(EMULATORS["iridium"](side="topside", tx=DOWN, rx=UP), IridiumEmulator)


def test_split_link_over_iridium_times_like_the_relay_plus_the_mailbox_session():
    """Through SplitCore + these drivers + these emulators, each message arrives one session set-up (8 s)
    after the relay's model says (the receiving 9603 fetches it in a mailbox session of its own, which the
    preset folds into its latency), plus the airtime of the 2-byte length prefix at 2400 bps."""
    from corobot.shared import topics
    from corobot.sim.modems.water import SimulatedSplitLink
    from tests.unit.test_split_link_core import M, V, label_request, labeller, relay_run

    link = SimulatedSplitLink("iridium", UP, DOWN, mission_id=M, seed=3, on_delivery=labeller)
    link.offer(V, topics.vehicle_out(M, "label_request"), label_request(), 0.0)
    link.run_until(3000.0)
    relay, _ = relay_run("iridium-sbd", [(0.0, label_request())], 3000.0, seed=3, frame_crc=False)
    assert [d.kind for _, d in link.delivered] == [k for _, k, _ in relay] == ["label_request", "label"]
    assert [d.payload for _, d in link.delivered] == [p for _, _, p in relay]
    (t_request, _), (t_label, _) = link.delivered
    extra = 8.0 + 2 * 8 / 2400
    assert t_request == pytest.approx(relay[0][0] + extra, abs=1e-9)
    assert t_label - t_request == pytest.approx(relay[1][0] - relay[0][0] + extra, abs=1e-9)


def test_mt_read_with_the_echo_back_on():
    """A modem power-cycled behind our back echoes again: the read skips the echo and turns it off."""
    driver = ready_driver()
    message = pack([b"xyz"])
    out = read_mt(
        driver, b"AT+SBDRB\r" + len(message).to_bytes(2, "big") + message + sbd_checksum(message) + b"\r\nOK\r\n"
    )
    assert out.frames == [b"xyz"] and out.errors == []
    assert out.to_port == b"ATE0\r"


@pytest.mark.parametrize("seed", range(12))
def test_garbage_mid_session_never_hangs_either_side(seed):
    """Random bytes into a driver in the middle of its work: counted errors, and both sides carry on."""
    rng = random.Random(seed)
    bench = iridium_bench()
    bench.send(bench.a, [b"before"])
    bench.send(bench.b, [b"down"])
    for _ in range(rng.randint(1, 6)):
        bench.now += rng.uniform(0.0, 6.0)
        bench.step()
        victim = rng.choice([bench.a, bench.b])
        garbage = bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
        bench.driver_out(victim, victim.driver.feed(garbage, bench.now))
        bench.emulator_out(victim, victim.emulator.feed(garbage, bench.now))  # and into the modem
    bench.run_until(lambda: bench.a.driver.ready(bench.now) and bench.b.driver.ready(bench.now), limit_s=900.0)
    bench.send(bench.a, [b"after"])
    bench.run_until(lambda: b"after" in bench.b.frames, limit_s=900.0)


def test_mailbox_check_due_while_busy_waits_for_idle():
    """A periodic check that comes due during an MO retry is made after it (and no deadline lies in the past:
    the bench asserts that on every step)."""
    bench = iridium_bench(vehicle_driver={"mailbox_check_s": 10.0}, vehicle_emulator={"failures": (32,)})
    t0 = bench.now
    bench.send(bench.a, [b"mo"])
    bench.run_until(lambda: bench.b.frames)
    assert bench.b.frames == [b"mo"]
    bench.run_until(lambda: bench.now >= t0 + 60.0)
    assert bytes(bench.a.to_modem).count(b"AT+SBDIX\r") >= 3  # the failed, the good one, then mailbox checks


def feed_bytewise(driver: IridiumDriver, data: bytes, now: float):
    """``data`` one byte a call: (bytes written to the port, frames, errors)."""
    to_port, frames, errors = b"", [], []
    for i in range(len(data)):
        out = driver.feed(data[i : i + 1], now)
        to_port += out.to_port
        frames += out.frames
        errors += out.errors
    return to_port, frames, errors


def test_ring_alert_between_session_and_read_loses_nothing_byte_by_byte():
    """The gateway holds two messages: the session reports MT status 1, one queued, and the modem's
    unsolicited SBDRING arrives after OK, before the driver's AT+SBDRB reaches it. The ring is a line
    (S = 0x53 cannot start a length <= 1960), not the read's length; both messages are read, no error."""
    driver = ready_driver()
    first, second = pack([b"label 1"]), pack([b"label 2"])
    assert driver.feed(b"\r\nSBDRING\r\n", 1.0).to_port == b"AT+SBDIXA\r"
    session = b"\r\n+SBDIX: 0, 0, 1, 1, %d, 1\r\n\r\nOK\r\n\r\nSBDRING\r\n" % len(first)
    to_port, frames, errors = feed_bytewise(driver, session, 9.0)
    assert to_port == b"AT+SBDRB\r" and frames == [] and errors == []
    read = len(first).to_bytes(2, "big") + first + sbd_checksum(first) + b"\r\nOK\r\n"
    to_port, frames, errors = feed_bytewise(driver, read, 9.1)
    assert frames == [b"label 1"] and errors == []
    assert to_port == b"AT+SBDIXA\r"  # the ring (and the queued count) fetch the second at once
    session = b"\r\n+SBDIX: 0, 0, 1, 2, %d, 0\r\n\r\nOK\r\n" % len(second)
    assert feed_bytewise(driver, session, 17.0) == (b"AT+SBDRB\r", [], [])
    read = len(second).to_bytes(2, "big") + second + sbd_checksum(second) + b"\r\nOK\r\n"
    assert feed_bytewise(driver, read, 17.1) == (b"", [b"label 2"], [])
    assert driver.ready(17.1)


def test_ring_alert_after_an_mo_session_with_mail_then_the_buffer_is_cleared():
    """The same after an MO session: read, then AT+SBDD0, its answer not confused with the ring."""
    driver = ready_driver()
    driver.transmit([b"status"], 2.0)
    message = pack([b"status"])
    feed_bytewise(driver, b"\r\nREADY\r\n", 2.0)
    to_port, _, errors = feed_bytewise(driver, b"\r\n0\r\n\r\nOK\r\n", 2.1)
    assert to_port == b"AT+SBDIX\r" and errors == []
    mt = pack([b"label 3"])
    session = b"\r\n+SBDIX: 0, 4, 1, 1, %d, 1\r\n\r\nOK\r\n\r\nSBDRING\r\n" % len(mt)
    to_port, _, errors = feed_bytewise(driver, session, 10.0)
    assert to_port == b"AT+SBDRB\r" and errors == []
    read = len(mt).to_bytes(2, "big") + mt + sbd_checksum(mt) + b"\r\nOK\r\n"
    to_port, frames, errors = feed_bytewise(driver, read, 10.1)
    assert frames == [b"label 3"] and errors == [] and to_port == b"AT+SBDD0\r"
    to_port, _, errors = feed_bytewise(driver, b"\r\n0\r\n\r\nOK\r\n", 10.2)
    assert to_port == b"AT+SBDIXA\r" and errors == []
    assert message  # (the MO message was the one written)


def test_queued_messages_with_ring_alerts_after_each_session_are_all_delivered():
    """The emulator rings after a session while its gateway still holds more (messages that arrived during an
    MO session of the vehicle's own): five waiting, all five read, no error."""
    bench = iridium_bench()
    bench.send(bench.a, [b"long status " * 20])
    for i in range(5):
        bench.emulator_out(bench.a, bench.a.emulator.from_water(pack([b"msg%d" % i]), bench.now))
    assert len(bench.a.emulator.gateway) == 5
    bench.run_until(lambda: len(bench.a.frames) == 5, limit_s=900.0)
    assert bench.a.frames == [b"msg%d" % i for i in range(5)]
    assert bench.a.errors == [] and bench.b.errors == []
