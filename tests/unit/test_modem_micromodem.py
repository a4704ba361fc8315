"""Micro-Modem driver against its emulator, in one process on a fake clock.

Oracles: NMEA checksums from Goby3's NMEA tests and the NMEA 0183 example
sentences; sentence formats from the Micro-Modem Software Interface Guide as
Goby3's MMDriver writes and parses them; frame sizes per rate from Goby's
PACKET_FRAME_COUNT / PACKET_SIZE tables.
"""

from __future__ import annotations

import random

import pytest

from corobot.link.channel import Link
from corobot.link.modems import DRIVERS
from corobot.link.modems.micromodem import MicroModemDriver, NMEAError, nmea_checksum, nmea_sentence, parse_nmea
from corobot.link.presets import preset
from corobot.shared import auth
from corobot.shared.errors import ConfigError
from corobot.sim.modems import EMULATORS
from corobot.sim.modems.micromodem import MicroModemEmulator


class Side:
    """One driver and the emulated modem on its serial port."""

    def __init__(self, driver, emulator) -> None:
        self.driver, self.emulator = driver, emulator
        self.frames: list[bytes] = []
        self.errors: list[str] = []
        self.transmitted = 0
        self.to_modem = bytearray()  # everything the driver wrote, for assertions


class Bench:
    """Two sides joined by a link.channel.Link (a -> b is up, b -> a is down), on a fake clock.

    Serial bytes cross at once; ``chunks`` cuts every write into pieces (a seeded
    generator), so drivers and emulators see arbitrary chunking.
    """

    def __init__(self, a: Side, b: Side, up, down, *, chunks: random.Random | None = None) -> None:
        self.a, self.b = a, b
        self.link = Link(up, down)
        self.now = 0.0
        self.chunks = chunks
        self.leaving: dict[int, list[float]] = {id(a): [], id(b): []}  # when each transmission's last bit leaves

    def channel(self, side: Side):
        return self.link.up if side is self.a else self.link.down

    def far(self, side: Side) -> Side:
        return self.b if side is self.a else self.a

    def _pieces(self, data: bytes) -> list[bytes]:
        if self.chunks is None:
            return [data]
        out, i = [], 0
        while i < len(data):
            n = self.chunks.randint(1, 7)
            out.append(data[i : i + n])
            i += n
        return out

    def driver_out(self, side: Side, out) -> None:
        side.frames += out.frames
        side.errors += out.errors
        side.transmitted += out.transmitted
        if out.to_port:
            side.to_modem += out.to_port
            for piece in self._pieces(out.to_port):
                self.emulator_out(side, side.emulator.feed(piece, self.now))

    def emulator_out(self, side: Side, out) -> None:
        for transmission in out.to_water:
            channel = self.channel(side)
            channel.transmit(transmission, self.now)
            cfg = channel.config
            self.leaving[id(side)].append(
                self.now + cfg.overhead_s_per_transmission + cfg.airtime_s(sum(len(f) for f in transmission))
            )
        if out.to_port:
            for piece in self._pieces(out.to_port):
                self.driver_out(side, side.driver.feed(piece, self.now))

    def start(self) -> None:
        for side in (self.a, self.b):
            self.driver_out(side, side.driver.start(self.now))

    def step(self) -> None:
        for side in (self.a, self.b):
            for _, frame in self.channel(self.far(side)).poll(self.now):
                self.emulator_out(side, side.emulator.from_water(frame, self.now))
            while self.leaving[id(side)] and self.leaving[id(side)][0] <= self.now:
                self.leaving[id(side)].pop(0)
                self.emulator_out(side, side.emulator.transmitted(self.now))
            self.emulator_out(side, side.emulator.tick(self.now))
            self.driver_out(side, side.driver.tick(self.now))
        for side in (self.a, self.b):  # a deadline at or before now would make a shell spin
            for part in (side.driver, side.emulator):
                deadline = part.next_deadline()
                assert deadline is None or deadline > self.now, f"{type(part).__name__}: {deadline} <= {self.now}"

    def next_time(self) -> float | None:
        times = [
            self.link.up.next_deadline(),
            self.link.down.next_deadline(),
            *(t[0] for t in self.leaving.values() if t),
        ]
        for side in (self.a, self.b):
            times += [side.driver.next_deadline(), side.emulator.next_deadline()]
        future = [t for t in times if t is not None and t > self.now]
        return min(future, default=None)

    def run_until(self, condition, limit_s: float = 600.0) -> None:
        """Advance the fake clock from deadline to deadline until ``condition()``."""
        end = self.now + limit_s
        self.step()
        while not condition():
            t = self.next_time()
            assert t is not None and t <= end, f"stuck at t={self.now:.3f} before the condition held"
            self.now = t
            self.step()

    def send(self, side: Side, frames: list[bytes]) -> None:
        """Transmit once the driver is ready and the water is free (the MAC's job; half duplex collides)."""
        self.run_until(lambda: side.driver.ready(self.now) and self.channel(side).can_transmit(self.now))
        self.driver_out(side, side.driver.transmit(frames, self.now))


def micromodem_bench(rate: int = 0, **kwargs) -> Bench:
    name = {0: "whoi-fsk0", 5: "whoi-psk5"}.get(rate, "whoi-fsk0")
    up, down = preset(name)
    if rate not in (0, 5):
        up, down = preset(name, frame_bytes=256, frames_per_transmission=8)
    a = Side(
        MicroModemDriver(side="vehicle", tx=up, rx=down, rate=rate), MicroModemEmulator(side="vehicle", tx=up, rx=down)
    )
    b = Side(
        MicroModemDriver(side="topside", tx=down, rx=up, rate=rate), MicroModemEmulator(side="topside", tx=down, rx=up)
    )
    bench = Bench(a, b, up, down, **kwargs)
    bench.start()
    bench.run_until(lambda: a.driver.ready(bench.now) and b.driver.ready(bench.now))
    return bench


# -- NMEA ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "sentence",
    [
        "$CCTXD,2,1,1,*7A",  # Goby3 src/test/util/nmea: cctxd_gen
        "$CCTXD,2,1,1*56",  # Goby3: cctxd_parse
        "$FOOBA,1,2,3,*75",  # Goby3: fooba
        "$GPRMC,225446,A,4916.45,N,12311.12,W,000.5,054.7,191194,020.3,E*68",  # NMEA 0183 RMC example
        "$GPHDT,75.5664,T*36",  # Goby3: gps_hdt
    ],
)
def test_checksums_match_published_sentences(sentence):
    body, _, given = sentence[1:].partition("*")
    assert nmea_checksum(body) == int(given, 16)
    name, fields = parse_nmea(sentence)
    assert name == body.split(",")[0]
    assert nmea_sentence(name, *fields) == (sentence.upper() if given.isupper() else sentence).encode() + b"\r\n"


def test_checksum_by_hand():
    # '$CCCFG,SRC,1': XOR of C,C,C,F,G,',',S,R,C,',',1
    body = "CCCFG,SRC,1"
    value = 0
    for byte in body.encode():
        value ^= byte
    assert nmea_sentence("CCCFG", "SRC", 1) == f"$CCCFG,SRC,1*{value:02X}\r\n".encode()
    assert value == 0x31 ^ 0x2C ^ 0x43 ^ 0x52 ^ 0x53 ^ 0x2C ^ 0x47 ^ 0x46 ^ 0x43 ^ 0x43 ^ 0x43


@pytest.mark.parametrize(
    "line", ["$CCTXD,2,1,1,*7B", "$CCTXD,2,1,1,*7", "CCTXD,2,1,1,*7A", "$CCTXD,2,1,1,", "$CC,1*5A", "$CCTXD,2,1,1,*ZZ"]
)
def test_bad_sentences_raise_one_error_type(line):
    with pytest.raises(NMEAError):
        parse_nmea(line)


# -- start-up -----------------------------------------------------------------------------------


def test_start_configures_src_then_becomes_ready():
    """Goby3's write_cfg order: CST, SRC, REV, RXP; then TXF (ours: the end of each packet)."""
    driver = MicroModemDriver(address=7)
    out = driver.start(0.0)
    assert out.to_port == nmea_sentence("CCCFG", "CST", 1)  # one command at a time
    assert not driver.ready(0.0)
    for t, (key, value), (next_key, next_value) in zip(
        (0.1, 0.2, 0.3, 0.4),
        (("CST", 1), ("SRC", 7), ("REV", 1), ("RXP", 1)),
        (("SRC", 7), ("REV", 1), ("RXP", 1), ("TXF", 1)),
    ):
        out = driver.feed(nmea_sentence("CACFG", key, value), t)
        assert out.to_port == nmea_sentence("CCCFG", next_key, next_value)
    assert not driver.ready(0.4)
    driver.feed(nmea_sentence("CACFG", "TXF", 1), 0.5)
    assert driver.ready(0.5)


def test_unanswered_command_is_resent_then_given_up():
    driver = MicroModemDriver(command_timeout_s=5.0, command_tries=3)
    first = driver.start(0.0).to_port
    assert driver.next_deadline() == 5.0
    assert driver.tick(4.9).to_port == b""
    assert driver.tick(5.0).to_port == first
    assert driver.tick(10.0).to_port == first
    out = driver.tick(15.0)
    assert any("giving up" in e for e in out.errors)
    assert out.to_port == nmea_sentence("CCCFG", "SRC", 1)
    assert not driver.ready(15.0)  # never heard the modem


def test_emulated_modem_takes_src_from_the_driver():
    bench = micromodem_bench()
    assert bench.a.emulator.address == 1 and bench.b.emulator.address == 2
    assert bench.a.errors == [] and bench.b.errors == []


# -- transmissions --------------------------------------------------------------------------------


def test_rate0_frame_round_trip_with_cycle_sentences():
    bench = micromodem_bench(rate=0)
    frame = bytes(range(32))  # the largest rate-0 frame
    bench.a.to_modem.clear()
    bench.send(bench.a, [frame])
    bench.run_until(lambda: bench.b.frames and bench.a.transmitted)
    assert bench.b.frames == [frame]
    assert bench.a.transmitted == 1
    wire = bytes(bench.a.to_modem)
    assert wire.startswith(nmea_sentence("CCCYC", 0, 1, 2, 0, 0, 1))
    assert nmea_sentence("CCTXD", 1, 2, 0, frame.hex().upper()) in wire
    assert bench.a.errors == [] and bench.b.errors == []
    # the frame arrives after 3 s overhead + 32 B at 80 bps + 1000 m / 1500 m/s; $CATXF came when it left
    assert bench.now == pytest.approx(3.0 + 3.2 + 1000 / 1500, abs=1e-6)


def test_rate5_eight_full_frames_and_a_short_one():
    bench = micromodem_bench(rate=5)
    frames = [bytes([i]) * 256 for i in range(7)] + [b"\x01\x02\x03"]
    bench.send(bench.a, frames)
    bench.run_until(lambda: len(bench.b.frames) == 8 and bench.a.transmitted)
    assert bench.b.frames == frames
    assert bench.a.errors == [] and bench.b.errors == []


def test_both_directions_take_turns():
    bench = micromodem_bench(rate=0)
    for i in range(3):
        bench.send(bench.a, [b"up%d" % i])
        bench.send(bench.b, [b"down%d" % i])
    bench.run_until(lambda: len(bench.a.frames) == 3 and len(bench.b.frames) == 3)
    assert bench.b.frames == [b"up0", b"up1", b"up2"]
    assert bench.a.frames == [b"down0", b"down1", b"down2"]


def test_empty_frame_takes_its_slot_but_is_not_delivered():
    """An empty $CCTXD is the modem's "no data"; the receiver drops blank frames (as Goby does)."""
    bench = micromodem_bench(rate=5)
    bench.send(bench.a, [b"first", b"", b"third"])
    bench.run_until(lambda: bench.a.transmitted == 1 and len(bench.b.frames) == 2)
    assert bench.b.frames == [b"first", b"third"]


def test_sealed_payload_bytes_pass_unchanged():
    key = bytes(range(32))
    sealed = auth.seal(key, int(auth.Sender.TOPSIDE), 123456789, b"\x93\x01label")
    bench = micromodem_bench(rate=0)
    bench.send(bench.b, [sealed])
    bench.run_until(lambda: bench.a.frames)
    assert bench.a.frames == [sealed]
    assert auth.open_(key, bench.a.frames[0]).payload == b"\x93\x01label"


def test_any_chunking_gives_the_same_result():
    bench = micromodem_bench(rate=5, chunks=random.Random(7))
    frames = [bytes(range(i, i + 200)) for i in range(4)]
    bench.send(bench.a, frames)
    bench.run_until(lambda: len(bench.b.frames) == 4)
    assert bench.b.frames == frames
    assert bench.a.errors == [] and bench.b.errors == []


def test_transmit_refuses_what_the_rate_cannot_carry():
    bench = micromodem_bench(rate=0)
    with pytest.raises(ValueError):
        bench.a.driver.transmit([b"x" * 33], bench.now)
    with pytest.raises(ValueError):
        bench.a.driver.transmit([b"a", b"b"], bench.now)
    bench.send(bench.a, [b"ok"])
    with pytest.raises(ValueError):  # a cycle is under way
        bench.a.driver.transmit([b"again"], bench.now)


@pytest.mark.parametrize(
    "rate, frames, size", [(0, 1, 32), (1, 3, 64), (2, 3, 64), (3, 2, 256), (4, 2, 256), (5, 8, 256)]
)
def test_frame_sizes_per_rate(rate, frames, size):
    driver = MicroModemDriver(rate=rate)
    assert (driver.frames_per_transmission, driver.frame_bytes) == (frames, size)


def test_rate_and_addresses_follow_side_and_preset():
    fsk_up, fsk_down = preset("whoi-fsk0")
    psk_up, psk_down = preset("whoi-psk5")
    vehicle = MicroModemDriver(side="vehicle", tx=fsk_up, rx=fsk_down)
    topside = MicroModemDriver(side="topside", tx=psk_down, rx=psk_up)
    assert (vehicle.rate, vehicle.address, vehicle.dest) == (0, 1, 2)
    assert (topside.rate, topside.address, topside.dest) == (5, 2, 1)
    assert MicroModemDriver(tx=preset("nanomodem")[0]).rate == 0  # 1 x 64 B: only rate 0's 1 x 32 B fits
    with pytest.raises(ConfigError) as info:  # 1 x 16 B: no rate fits
        MicroModemDriver(tx=preset("whoi-fsk0", frame_bytes=16)[0])
    assert info.value.field == "micromodem.rate"
    with pytest.raises(ConfigError):
        MicroModemDriver(tx=fsk_up, rate=5)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"address": 0}, "micromodem.address"),
        ({"rate": 6}, "micromodem.rate"),
        ({"dest": 128}, "micromodem.dest"),
        ({"command_tries": 0}, "micromodem.command_tries"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        MicroModemDriver(**kwargs)
    assert info.value.field == field


# -- what the modem says that is not data ---------------------------------------------------------


def ready_driver(**kwargs) -> MicroModemDriver:
    driver = MicroModemDriver(**kwargs)
    driver.start(0.0)
    for key, value in (("CST", 1), ("SRC", driver.address), ("REV", 1), ("RXP", 1), ("TXF", 1)):
        driver.feed(nmea_sentence("CACFG", key, value), 0.0)
    assert driver.ready(0.0)
    return driver


def test_received_data_for_us_or_broadcast_only():
    driver = ready_driver(address=3)
    out = driver.feed(
        nmea_sentence("CARXD", 1, 3, 0, 1, "CAFE")
        + nmea_sentence("CARXD", 1, 0, 0, 1, "BEEF")
        + nmea_sentence("CARXD", 1, 4, 0, 1, "DEAD"),
        1.0,
    )
    assert out.frames == [b"\xca\xfe", b"\xbe\xef"]
    assert out.errors == []


def test_garbage_partial_lines_and_bad_checksums_are_counted_drops():
    driver = ready_driver(address=3)
    good = nmea_sentence("CARXD", 1, 3, 0, 1, "0102")
    bad_checksum = good.replace(b"*", b"0*")  # same checksum, one more character
    out = driver.feed(b"\x00\xff\x17garbage\r\n" + bad_checksum + b"xx" + good[:10], 1.0)
    assert out.frames == []
    assert len(out.errors) == 2  # the garbage line, the bad checksum
    out = driver.feed(good[10:] + b"$CARXD,1,3,0,1,ZZ*00\r\n" + b"A" * 2000, 1.1)
    assert out.frames == [b"\x01\x02"]  # the partial line was kept and completed
    assert len(out.errors) == 3  # 'xx' before its '$', bad checksum on the ZZ line, the overlong run
    out = driver.feed(nmea_sentence("CARXD", 1, 3, 0, 1, "ABC") + nmea_sentence("CARXD", 1, 3, 0, 1), 1.2)
    assert out.frames == [] and len(out.errors) == 2  # odd hex, missing field
    assert driver.ready(1.2)


def test_modem_error_during_a_cycle_abandons_it():
    driver = ready_driver(address=1)
    driver.transmit([b"hello"], 1.0)
    driver.feed(nmea_sentence("CACYC", 0, 1, 0, 0, 0, 1), 1.1)
    assert not driver.ready(1.1)
    out = driver.feed(nmea_sentence("CAERR", "000001", "DATA_TIMEOUT", 1), 1.2)
    assert any("DATA_TIMEOUT" in e for e in out.errors)
    assert any("abandoned" in e for e in out.errors)
    assert out.transmitted == 0
    assert driver.ready(1.2)


def test_emulator_data_timeout_reaches_the_driver_as_an_error():
    emulator = MicroModemEmulator(address=1, revision_period_s=None)
    out = emulator.feed(nmea_sentence("CCCYC", 0, 1, 2, 0, 0, 1), 0.0)
    assert nmea_sentence("CADRQ", "000000", 1, 2, 0, 32, 1) in out.to_port
    assert emulator.next_deadline() == 5.0
    out = emulator.tick(5.0)
    assert out.to_port == nmea_sentence("CAERR", "000005", "DATA_TIMEOUT", 1)
    assert out.to_water == []


def test_stalled_cycle_times_out():
    driver = ready_driver(cycle_timeout_s=30.0)
    driver.transmit([b"x"], 0.0)
    driver.feed(nmea_sentence("CACYC", 0, 1, 0, 0, 0, 1), 0.1)
    assert driver.next_deadline() == pytest.approx(30.1)
    out = driver.tick(30.1)
    assert any("no progress" in e for e in out.errors)
    assert driver.ready(30.1)


def test_unexpected_data_request_is_answered_empty():
    driver = ready_driver(address=1)
    out = driver.feed(nmea_sentence("CADRQ", "120000", 1, 5, 1, 32, 1), 1.0)
    assert out.to_port == nmea_sentence("CCTXD", 1, 5, 1, "")


def test_reboot_reconfigures_and_abandons_the_cycle():
    bench = micromodem_bench(rate=0)
    bench.send(bench.a, [b"in the water"])
    bench.now += 1.0  # mid-packet: the frames have left, $CATXF has not come
    bench.emulator_out(bench.a, bench.a.emulator.reboot(bench.now))
    assert any("rebooted" in e for e in bench.a.errors)
    assert any("abandoned" in e for e in bench.a.errors)
    bench.run_until(lambda: bench.a.driver.ready(bench.now))
    assert bench.a.emulator.address == 1  # the driver set SRC again
    bench.send(bench.a, [b"after"])
    bench.run_until(lambda: len(bench.b.frames) == 2 and bench.a.transmitted)
    assert bench.b.frames == [b"in the water", b"after"]
    assert bench.a.transmitted == 1  # the abandoned cycle's $CATXF was lost with the reboot


def test_heartbeat_revision_and_acks_are_read():
    driver = ready_driver(address=1)
    out = driver.feed(
        nmea_sentence("CAREV", "000010", "AUV", "0.94.0.00")
        + nmea_sentence("CAACK", 2, 1, 1, 0)
        + nmea_sentence("CAMSG", "BAD_CRC", 4),
        10.0,
    )
    assert driver.revision == "0.94.0.00"
    assert driver.acks == 1
    assert out.errors == ["micromodem: a received frame failed the modem's CRC"]


def test_emulator_answers_bad_input_with_caerr_and_never_raises():
    emulator = MicroModemEmulator(revision_period_s=None)
    rng = random.Random(3)
    for _ in range(300):
        emulator.feed(bytes(rng.randrange(256) for _ in range(rng.randint(1, 40))), 1.0)
    out = emulator.feed(b"$CCCYC,0,1,2,0,0,1*00\r\n$CCFOO,1\r\n$CCTXD,1,2,0,AB\r\n", 2.0)
    assert out.to_port.count(b"$CAERR") == 3
    assert out.to_water == []


def test_registered_by_name():
    up, down = preset("whoi-psk5")
    assert DRIVERS["micromodem"](side="topside", tx=down, rx=up).rate == 5
    assert isinstance(EMULATORS["micromodem"](side="topside", tx=down, rx=up), MicroModemEmulator)


# -- the whole split link: two SplitCores, these drivers, these emulators, the water --------------


@pytest.mark.parametrize("name", ["whoi-fsk0", "whoi-psk5"])
def test_split_link_over_micromodems_times_like_the_relay(name):
    """A label request up and its label down through SplitCore + this driver + this emulator cross at the
    very times the relay's model (RelayCore) gives for the preset: the modem protocol adds no time."""
    from corobot.shared import topics
    from corobot.sim.modems.water import SimulatedSplitLink
    from tests.unit.test_split_link_core import M, V, label_request, labeller, relay_run

    up, down = preset(name)
    link = SimulatedSplitLink("micromodem", up, down, mission_id=M, seed=3, on_delivery=labeller)
    link.offer(V, topics.vehicle_out(M, "label_request"), label_request(), 0.0)
    link.run_until(3000.0)
    relay, _ = relay_run(name, [(0.0, label_request())], 3000.0, seed=3, frame_crc=False)
    assert [d.kind for _, d in link.delivered] == [k for _, k, _ in relay] == ["label_request", "label"]
    assert [d.payload for _, d in link.delivered] == [p for _, _, p in relay]
    for (t_split, _), (t_relay, _, _) in zip(link.delivered, relay):
        assert t_split == pytest.approx(t_relay, abs=1e-9)


@pytest.mark.parametrize("seed", range(12))
def test_garbage_mid_cycle_never_hangs_either_side(seed):
    """Random bytes into a driver in the middle of a cycle: counted errors, and both sides carry on."""
    rng = random.Random(seed)
    bench = micromodem_bench(rate=5)
    bench.send(bench.a, [b"before"])
    for _ in range(rng.randint(1, 6)):
        bench.now += rng.uniform(0.0, 2.0)
        bench.step()
        victim = rng.choice([bench.a, bench.b])
        garbage = bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
        bench.driver_out(victim, victim.driver.feed(garbage, bench.now))
        bench.emulator_out(victim, victim.emulator.feed(garbage, bench.now))  # and into the modem
    bench.run_until(lambda: bench.a.driver.ready(bench.now) and bench.b.driver.ready(bench.now), limit_s=900.0)
    bench.send(bench.a, [b"after"])
    bench.run_until(lambda: b"after" in bench.b.frames, limit_s=900.0)


def test_lost_echoes_do_not_stall_or_repeat_the_cycle():
    """$CACYC and $CATXD lost on the line: the next request or the packet itself stands for them."""
    driver = ready_driver(address=1, dest=2, rate=5, keepalive_s=None)  # (the keep-alive has its own test)
    assert driver.transmit([b"a", b"b"], 0.0).to_port == nmea_sentence("CCCYC", 0, 1, 2, 5, 0, 2)
    out = driver.feed(nmea_sentence("CADRQ", "000000", 1, 2, 0, 256, 1), 0.1)  # no $CACYC before it
    assert out.to_port == nmea_sentence("CCTXD", 1, 2, 0, "61")
    out = driver.feed(nmea_sentence("CADRQ", "000000", 1, 2, 0, 256, 2), 0.2)  # no $CATXD before it
    assert out.to_port == nmea_sentence("CCTXD", 1, 2, 0, "62")
    out = driver.feed(nmea_sentence("CATXP", 2) + nmea_sentence("CATXF", 2), 1.0)  # nor this time
    assert out.transmitted == 1 and out.to_port == b"" and out.errors == []
    assert driver.tick(100.0).to_port == b""  # nothing is written again
    assert driver.ready(100.0)


def test_a_slow_host_gets_data_timeout_only_for_the_frame_it_is_late_with():
    emulator = MicroModemEmulator(address=1, revision_period_s=None)
    emulator.feed(nmea_sentence("CCCYC", 0, 1, 2, 5, 0, 3), 0.0)
    for i, t in enumerate((4.0, 8.0)):  # each answer within 5 s of its own request
        out = emulator.feed(nmea_sentence("CCTXD", 1, 2, 0, "AA"), t)
        assert nmea_sentence("CADRQ", hhmmss_of(t), 1, 2, 0, 256, i + 2) in out.to_port
        assert emulator.tick(t + 1.5).to_port == b""  # the first request's timer is not this one's
    assert emulator.next_deadline() == 13.0
    assert emulator.tick(13.0).to_port == nmea_sentence("CAERR", "000013", "DATA_TIMEOUT", 3)


def hhmmss_of(t: float) -> str:
    from corobot.link.modems.micromodem import hhmmss

    return hhmmss(t)


def test_lossy_split_link_over_micromodems_delivers_what_the_relay_delivers():
    """Ten requests 300 s apart over a 5 % lossy whoi-fsk0 link: the same deliveries as the relay, same seed."""
    from corobot.shared import topics
    from corobot.sim.modems.water import SimulatedSplitLink
    from tests.unit.test_split_link_core import M, V, label_request, labeller, relay_run

    requests = [(300.0 * i, label_request(image_id=i, jpeg_bytes=120)) for i in range(10)]
    relay, _ = relay_run("whoi-fsk0", requests, 4000.0, seed=11, frame_crc=False, loss_probability=0.05)
    up, down = preset("whoi-fsk0", loss_probability=0.05)
    link = SimulatedSplitLink("micromodem", up, down, mission_id=M, seed=11, on_delivery=labeller)
    for t, payload in requests:
        link.run_until(t)
        link.offer(V, topics.vehicle_out(M, "label_request"), payload, t)
    link.run_until(4000.0)
    split = [(t, d.kind, d.payload) for t, d in link.delivered]
    assert 3 <= sum(k == "label_request" for _, k, _ in relay) < 10  # some thumbnails lost, some not
    assert [(k, p) for _, k, p in split] == [(k, p) for _, k, p in relay]
    assert [t for t, _, _ in split] == pytest.approx([t for t, _, _ in relay], abs=1e-9)


# -- against Goby3's MMDriver: clock, CST/RXP, keep-alive, a refused TXF, the mini-packet's end ------------


def test_data_request_before_the_mini_packets_end_does_not_end_the_transmission_early():
    """Rate 0: the cycle-init mini-packet's $CATXF may come after the data request was answered; the
    transmission ends at the data packet's $CATXF, the second, not at the mini-packet's."""
    driver = ready_driver(address=1, dest=2, rate=0)
    driver.transmit([b"x" * 20], 0.0)
    driver.feed(nmea_sentence("CACYC", 0, 1, 2, 0, 0, 1), 0.1)
    assert driver.feed(nmea_sentence("CADRQ", "000000", 1, 2, 0, 32, 1), 0.2).to_port.startswith(b"$CCTXD")
    out = driver.feed(
        nmea_sentence("CATXD", 1, 2, 0, 20) + nmea_sentence("CATXP", 0) + nmea_sentence("CATXF", 0), 0.3
    )  # the mini-packet ends only now
    assert out.transmitted == 0 and not driver.ready(0.3)
    out = driver.feed(nmea_sentence("CATXP", 20) + nmea_sentence("CATXF", 20), 3.5)
    assert out.transmitted == 1 and driver.ready(3.5)


def test_a_firmware_without_txf_is_ready_at_once_and_ends_packets_by_xst():
    """The emulated firmware has no TXF: the refusal gives the command up at once (it waited out 3 x 5 s
    of retries, ready after 16.2 s), XST replaces it, and transmissions still end and count."""
    up, down = preset("whoi-fsk0")
    a = Side(
        MicroModemDriver(side="vehicle", tx=up, rx=down),
        MicroModemEmulator(side="vehicle", tx=up, rx=down, refuse_cfg=("TXF",)),
    )
    b = Side(MicroModemDriver(side="topside", tx=down, rx=up), MicroModemEmulator(side="topside", tx=down, rx=up))
    bench = Bench(a, b, up, down)
    bench.start()
    bench.run_until(lambda: a.driver.ready(bench.now) and b.driver.ready(bench.now))
    assert bench.now < 1.0
    assert [e for e in a.errors if "refused" in e] == [a.errors[0]] and "$CCCFG,TXF,1" in a.errors[0]
    assert a.emulator.nvram["XST"] == "1"
    bench.send(a, [b"frame one"])
    bench.run_until(lambda: b.frames and a.transmitted == 1)
    assert b.frames == [b"frame one"]
    bench.send(a, [b"frame two"])
    bench.run_until(lambda: a.transmitted == 2)


def test_the_modem_clock_is_set_ccclk_on_mm1_cctms_on_mm2():
    import datetime

    utc = datetime.datetime(2026, 12, 20, 15, 4, 5, 700_000, tzinfo=datetime.timezone.utc)
    driver = MicroModemDriver(address=1, utc_now=lambda: utc)
    driver.start(0.0)
    wire = b""
    for key, value in (("CST", 1), ("SRC", 1), ("REV", 1), ("RXP", 1), ("TXF", 1)):
        wire = driver.feed(nmea_sentence("CACFG", key, value), 0.1).to_port
    assert wire == nmea_sentence("CCCLK", 2026, 12, 20, 15, 4, 6)  # one second ahead, as Goby
    assert not driver.ready(0.1)
    driver.feed(nmea_sentence("CACLK", 2026, 12, 20, 15, 4, 6), 0.2)
    assert driver.ready(0.2) and driver.clock_set
    mm2 = MicroModemDriver(address=1, utc_now=lambda: utc)
    mm2.start(0.0)
    mm2.feed(nmea_sentence("CAREV", "150405", "AUV", "2.0.16421"), 0.0)
    for key, value in (("CST", 1), ("SRC", 1), ("REV", 1), ("RXP", 1), ("TXF", 1)):
        wire = mm2.feed(nmea_sentence("CACFG", key, value), 0.1).to_port
    assert wire == nmea_sentence("CCTMS", "2026-12-20T15:04:06Z", 0)
    emulator = MicroModemEmulator()
    assert emulator.feed(wire, 0.2).to_port == nmea_sentence("CATMS", "2026-12-20T15:04:06Z", 0)
    assert emulator.clock == ("2026-12-20T15:04:06Z",)


def test_keep_alive_asks_a_silent_modem_and_is_not_ready_without_an_answer():
    driver = ready_driver(keepalive_s=10.0, command_timeout_s=5.0, command_tries=2)
    assert driver.next_deadline() == 10.0
    assert driver.tick(10.0).to_port == nmea_sentence("CCCFQ", "SRC")  # Goby's keep-alive
    assert not driver.ready(10.0)
    driver.feed(nmea_sentence("CACFG", "SRC", 1), 10.5)
    assert driver.ready(10.5)
    assert driver.tick(20.5).to_port == nmea_sentence("CCCFQ", "SRC")
    driver.tick(25.5)
    out = driver.tick(30.5)
    assert any("giving up" in e for e in out.errors) and not driver.ready(30.5)
    driver.feed(nmea_sentence("CAREV", "000031", "AUV", "0.94.0.00"), 31.0)  # it speaks again
    assert driver.ready(31.0)


def test_receive_statistics_and_packet_start_are_read():
    driver = ready_driver()
    driver.feed(nmea_sentence("CARXP", 0), 5.0)
    assert driver.receiving_since == 5.0
    driver.feed(nmea_sentence("CACST", 6, 0, "150405.0000", 0, 120, 175, 100, 20, 1, 2), 8.0)
    assert driver.receive_stats[:2] == ["6", "0"] and driver.receiving_since is None
