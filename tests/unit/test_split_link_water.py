"""sim/modems/water.py: two emulators joined by the channel model -- timing by hand, the half-duplex hold,
blackouts, the relay's loss seeds -- and the pty shell carrying bytes between real serial devices."""

from __future__ import annotations

import threading

import pytest

from corobot.link.modems.transparent import cobs_encode, encode_transmission
from corobot.link.presets import preset
from corobot.link.simulator import LinkSimulator
from corobot.sim.modems.water import WaterShell, build_water

V, T = "vehicle", "topside"


def frames_out(data: bytes) -> list[bytes]:
    from corobot.link.modems.transparent import CobsReader

    packets, errors = CobsReader(1 << 12).feed(data)
    assert not errors
    return [p for p in packets if p is not None]


def test_a_frame_arrives_after_overhead_airtime_and_range_delay():
    up, down = preset("whoi-fsk0")
    w = build_water("transparent", up, down)
    assert w.feed(V, encode_transmission([bytes(range(1, 31))]), 5.0) == {}
    t = 5.0 + 3.0 + 30 * 8 / 80 + 1000 / 1500  # hand-computed
    assert w.next_deadline() == pytest.approx(5.0 + 3.0 + 3.0)  # first, the last bit leaves (emulator told)
    assert w.advance(t - 1e-6) == {}
    assert frames_out(w.advance(t)[T]) == [bytes(range(1, 31))]


def test_half_duplex_holds_a_packet_while_the_far_side_is_in_the_water():
    up, down = preset("whoi-fsk0")
    w = build_water("transparent", up, down)
    w.feed(V, encode_transmission([bytes(20)]), 0.0)
    busy_until = 3.0 + 20 * 8 / 80 + 1000 / 1500
    w.feed(T, encode_transmission([bytes(10)]), 1.0)  # the topside modem got a packet meanwhile: it waits
    out = w.advance(busy_until)
    assert T in out and V not in out  # the vehicle's frame arrived; the topside's has only just started
    t_down = busy_until + 3.0 + 10 * 8 / 80 + 1000 / 1500
    assert w.advance(t_down - 1e-6) == {}
    assert frames_out(w.advance(t_down)[V]) == [bytes(10)]
    assert w.stats[T]["deferred"] == 1 and w.stats[V]["deferred"] == 0


def test_a_packet_sent_into_a_blackout_is_lost_and_counted():
    up, down = preset("iridium-sbd", blackouts=[(10.0, 20.0)])
    w = build_water("transparent", up, down)
    w.feed(V, encode_transmission([b"\x01\x02"]), 12.0)
    assert w.advance(100.0) == {}
    assert w.stats[V]["lost_in_blackout"] == 1
    w.feed(V, encode_transmission([b"\x01\x02"]), 100.0)
    assert frames_out(w.advance(200.0)[T]) == [b"\x01\x02"]


def test_losses_follow_the_relay_seed_derivation():
    """The same frames, the same seed: the water loses exactly the frames the relay's model loses."""
    up, down = preset("whoi-psk5", loss_probability=0.5)
    frames = [bytes([i + 1]) * 20 for i in range(8)]
    w = build_water("transparent", up, down, seed=42)
    w.feed(V, encode_transmission(frames), 0.0)
    got = frames_out(w.advance(60.0).get(T, b""))
    sim = LinkSimulator(up, down, seed=42)
    sim.link.up.transmit(frames, 0.0)
    expected = [f for _, f in sim.link.up.poll(60.0)]
    assert got == expected and 0 < len(got) < 8


def test_the_shell_carries_bytes_between_two_real_serial_devices():
    serial = pytest.importorskip("serial")
    up, down = preset("lan")
    shell = WaterShell(build_water("transparent", up, down))
    stop = threading.Event()
    thread = threading.Thread(target=shell.run, args=(stop,), kwargs={"poll_s": 0.02}, daemon=True)
    thread.start()
    try:
        a = serial.serial_for_url(shell.paths[V], baudrate=19200, timeout=5)
        b = serial.serial_for_url(shell.paths[T], baudrate=19200, timeout=5)
        frame = bytes(range(256))[:200]  # every byte value but a few: raw mode, no line discipline
        a.write(encode_transmission([frame]))
        expected = cobs_encode(frame) + b"\x00"
        got = b.read(len(expected))
        assert got == expected
        a.close()  # the driver may close and reopen its device: the water holds the slave end
        a = serial.serial_for_url(shell.paths[V], baudrate=19200, timeout=5)
        b.write(encode_transmission([b"back"]))
        assert a.read(len(cobs_encode(b"back")) + 1) == cobs_encode(b"back") + b"\x00"
        a.close()
        b.close()
        assert shell.stats()[V]["bytes_from_driver"] > 200
    finally:
        stop.set()
        thread.join(5)
        shell.close()
    assert not thread.is_alive()
