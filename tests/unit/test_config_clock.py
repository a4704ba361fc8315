import json
import time
from dataclasses import dataclass

import pytest

from corobot.shared.clock import FakeClock, ScaledClock
from corobot.shared.config import build_config
from corobot.shared.errors import ConfigError


@dataclass(frozen=True, slots=True, kw_only=True)
class Inner:
    rate_hz: float = 1.0
    pair: tuple[float, float] = (0.0, 1.0)
    spans: tuple[tuple[float, float], ...] = ()

    def validate(self):
        if self.rate_hz <= 0:
            raise ConfigError("inner.rate_hz", "must be > 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class Outer:
    name: str = "x"
    count: int = 3
    on: bool = False
    inner: Inner = Inner()


def test_defaults_toml_and_overrides_merge(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('name = "dive"\n[inner]\nrate_hz = 2\nspans = [[10, 20], [30, 40.5]]\n')
    c = build_config(Outer, f, {"count": "7", "inner.pair": [1, 2], "on": "true"})
    assert c == Outer(
        name="dive", count=7, on=True, inner=Inner(rate_hz=2.0, pair=(1.0, 2.0), spans=((10.0, 20.0), (30.0, 40.5)))
    )


@pytest.mark.parametrize(
    "data, field",
    [
        ({"cont": 1}, "cont"),
        ({"count": 1.5}, "count"),
        ({"on": 3}, "on"),
        ({"inner.rate_hz": "fast"}, "inner.rate_hz"),
        ({"inner.rate_hz": -1}, "inner.rate_hz"),
        ({"inner.pair": [1]}, "inner.pair"),
        ({"inner.spans": [[1, "a"]]}, "inner.spans[0][1]"),
    ],
)
def test_bad_values_name_the_field(data, field):
    with pytest.raises(ConfigError) as info:
        build_config(Outer, None, data)
    assert info.value.field == field


def test_bad_toml_file_is_named(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("name = \n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        build_config(Outer, f)
    with pytest.raises(ConfigError, match="config file not found"):
        build_config(Outer, tmp_path / "missing.toml")


def test_fake_clock_advances_by_hand_and_never_goes_back():
    c = FakeClock(5.0)
    c.sleep(2.0)
    assert c.now() == 7.0
    with pytest.raises(ValueError):
        c.set(1.0)


def test_scaled_clock_runs_faster():
    c = ScaledClock(1000.0)
    t0 = c.now()
    c.sleep(50.0)  # 50 ms of wall time
    assert c.now() - t0 >= 50.0
    with pytest.raises(ValueError):
        ScaledClock(0)


@pytest.mark.parametrize("scale", [0.5, 1.0, 20.0, 1000.0])
def test_scaled_clock_runs_exactly_scale_times_wall_time(scale):
    """Oracle: time.monotonic. Each clock reading is bracketed by two wall readings, so the scaled
    elapsed time must lie in [scale * (inner wall span), scale * (outer wall span)] -- both bounds,
    however loaded the machine (no fixed sleep: poll until enough wall time has passed)."""
    import time

    eps = 1e-9
    before = time.monotonic()
    clock = ScaledClock(scale, start_s=7.0)
    a0 = time.monotonic()
    c0 = clock.now()
    b0 = time.monotonic()
    assert 7.0 <= c0 <= 7.0 + scale * (b0 - before) * (1 + eps) + eps  # starts at start_s
    deadline = a0 + 0.2
    while time.monotonic() < deadline:
        pass
    a1 = time.monotonic()
    c1 = clock.now()
    b1 = time.monotonic()
    inner, outer = a1 - b0, b1 - a0  # wall time surely between / at most around the two readings
    assert scale * inner * (1 - eps) <= c1 - c0 <= scale * outer * (1 + eps)


def test_scaled_clock_sleep_takes_mission_time_divided_by_scale():
    import time

    clock = ScaledClock(40.0)
    w0, c0 = time.monotonic(), clock.now()
    clock.sleep(2.0)  # 50 ms of wall time
    w1, c1 = time.monotonic(), clock.now()
    assert w1 - w0 >= 0.05 * (1 - 1e-6)  # not sooner: a clock running fast would wake early
    assert c1 - c0 >= 2.0 * (1 - 1e-6)
    assert c1 - c0 <= 40.0 * (time.monotonic() - w0) * (1 + 1e-9)


# ------------------------------------------------------------------ ResumableClock: one mission time across restarts
class FakeMonotonic:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def test_resumable_clock_resumes_from_its_state_file_and_never_goes_back(tmp_path):
    import json

    from corobot.shared.clock import ResumableClock

    path = tmp_path / "data" / "clock.json"
    mono = FakeMonotonic()
    c = ResumableClock(path, scale=10.0, autosave=False, monotonic=mono)
    assert c.now() == 0.0 and not c.resumed and path.exists()  # created at once
    mono.t += 3.0
    assert c.now() == 30.0
    assert c.save() == 30.0 and json.loads(path.read_text())["mission_time_s"] == 30.0
    mono.t += 1.0  # 10 more mission seconds, then a kill -9: not saved
    # restart (another scale, another monotonic origin): resumes at the last save, then runs on
    mono2 = FakeMonotonic(5.0)
    c2 = ResumableClock(path, scale=2.0, autosave=False, monotonic=mono2)
    assert c2.resumed and c2.now() == 30.0
    mono2.t += 1.0
    assert c2.now() == 32.0
    assert c2.close() == 32.0
    # a caller that knows a later time (the latest stamp in its stores) wins over the file
    c3 = ResumableClock(path, at_least_s=40.0, autosave=False, monotonic=FakeMonotonic())
    assert c3.now() == 40.0
    c3.close()
    assert ResumableClock(path, at_least_s=1.0, autosave=False, monotonic=FakeMonotonic()).now() == 40.0


def test_resumable_clock_saves_periodically_and_survives_a_bad_state_file(tmp_path):
    import json
    import time

    from corobot.shared.clock import ResumableClock

    path = tmp_path / "clock.json"
    path.write_text("{torn")
    c = ResumableClock(path, scale=1000.0, save_every_wall_s=0.05)
    try:
        assert c.start_s == 0.0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and json.loads(path.read_text())["mission_time_s"] < 100.0:
            time.sleep(0.02)
        assert json.loads(path.read_text())["mission_time_s"] >= 100.0  # saved by the thread, no close()
    finally:
        last = c.close()
    assert json.loads(path.read_text())["mission_time_s"] == last
    assert not list(tmp_path.glob(".*.tmp"))


def test_the_topside_station_resumes_its_mission_clock_from_its_data_folder(tmp_path):
    import dataclasses

    from corobot.topside.config import StationConfig
    from corobot.topside.station import TopsideStation

    unkeyed = {"insecure": True} if "insecure" in {f.name for f in dataclasses.fields(StationConfig)} else {}
    config = StationConfig(mission="m", data_dir=str(tmp_path / "topside"), time_scale=1000.0, **unkeyed)
    first = TopsideStation(config)
    time.sleep(0.05)
    first.shutdown()  # never set up: closing still saves the clock
    stopped_at = json.loads((tmp_path / "topside" / "clock.json").read_text())["mission_time_s"]
    assert stopped_at >= 50.0
    again = TopsideStation(config)
    try:
        assert again.clock.now() >= stopped_at  # a --blackout or exit_after_s keeps counting from the start
    finally:
        again.shutdown()
