"""Kinematic vehicle: turn-rate limit, reaching a waypoint, depth hold, velocity targets, determinism, geodesy."""

import math

import pytest

from corobot.sim.autopilot.kinematics import (
    GeoOrigin,
    KinematicLimits,
    KinematicState,
    KinematicVehicle,
    Target,
    wrap_pi,
)


def make(**limits):
    return KinematicVehicle(KinematicLimits(**limits))


def test_turn_rate_is_limited():
    v = make(max_turn_rate_rad_s=math.radians(10), max_speed_m_s=1.0)
    v.set_target(Target(north_m=0.0, east_m=100.0))  # due east: a 90 degree turn
    v.step(1.0)
    assert v.state.heading_rad == pytest.approx(math.radians(10), abs=1e-9)
    v.step(8.0)
    assert v.state.heading_rad == pytest.approx(math.radians(90), abs=1e-9)


def test_slows_while_pointing_away_then_reaches_waypoint_without_overshoot():
    v = make(max_speed_m_s=2.0, max_turn_rate_rad_s=math.radians(45))
    v.set_target(Target(north_m=-10.0, east_m=0.0))  # behind it
    v.step(0.05)
    assert v.state.speed_m_s == pytest.approx(0.0, abs=1e-9)  # turns on the spot first
    for _ in range(400):
        v.step(0.1)
    s = v.state
    assert (s.north_m, s.east_m) == pytest.approx((-10.0, 0.0), abs=1e-9)
    assert s.speed_m_s == pytest.approx(0.0, abs=1e-9)


def test_speed_never_exceeds_limit_and_cruise_cap():
    v = make(max_speed_m_s=1.5)
    v.set_target(Target(north_m=100.0, east_m=0.0))
    v.step(2.0)
    assert v.state.speed_m_s == pytest.approx(1.5)
    v.set_target(Target(north_m=100.0, east_m=0.0, speed_m_s=0.5))
    v.step(1.0)
    assert v.state.speed_m_s == pytest.approx(0.5)


def test_depth_hold_rate_and_surface_clamp():
    v = make(max_vertical_rate_m_s=0.5)
    v.set_target(Target(north_m=0.0, east_m=0.0, depth_m=3.0))
    v.step(2.0)
    assert v.state.depth_m == pytest.approx(1.0)
    v.step(10.0)
    assert v.state.depth_m == pytest.approx(3.0)
    v.set_target(Target(vd_m_s=-5.0))  # ascend hard: rate limited and cannot fly
    v.step(1.0)
    assert v.state.depth_m == pytest.approx(2.5)
    v.step(20.0)
    assert v.state.depth_m == 0.0


def test_velocity_target_and_yaw_when_stationary():
    v = make(max_speed_m_s=2.0, max_turn_rate_rad_s=math.pi)
    v.set_target(Target(vn_m_s=0.0, ve_m_s=1.0))
    v.step(1.0)
    v.step(1.0)
    assert v.state.heading_rad == pytest.approx(math.pi / 2)
    assert v.state.ve_m_s == pytest.approx(1.0)
    v.set_target(Target(north_m=v.state.north_m, east_m=v.state.east_m, yaw_rad=-math.pi / 2))
    v.step(2.0)
    assert v.state.heading_rad == pytest.approx(-math.pi / 2)


def test_hold_target_none_stops():
    v = make()
    v.set_target(Target(north_m=50.0, east_m=0.0))
    v.step(5.0)
    v.set_target(None)
    before = v.state
    v.step(5.0)
    assert (v.state.north_m, v.state.east_m) == (before.north_m, before.east_m)


def test_deterministic_bit_for_bit():
    def run():
        v = make()
        for i, t in enumerate(
            [
                Target(north_m=20, east_m=5, depth_m=2),
                Target(vn_m_s=-1, ve_m_s=0.3),
                Target(north_m=-3, east_m=-7, yaw_rad=1.0),
            ]
        ):
            v.set_target(t)
            for k in range(37):
                v.step(0.013 * (k % 5 + 1))
        return v.state

    assert run() == run()


def test_battery_drains_linearly_and_faster_when_moving():
    idle = make()
    idle.step(3600.0)
    assert idle.state.battery_pct == pytest.approx(95.0)
    moving = make(max_speed_m_s=1.0)
    moving.set_target(Target(vn_m_s=1.0, ve_m_s=0.0))
    moving.step(3600.0)
    assert moving.state.battery_pct == pytest.approx(85.0, abs=0.01)
    assert moving.battery_voltage_v() < idle.battery_voltage_v()


def test_geodetic_round_trip_and_scale():
    o = GeoOrigin(lat_deg=42.0, lon_deg=-71.0, alt_m=5.0)
    lat, lon, alt = o.ned_to_geodetic(1000.0, -500.0, 3.0)
    assert alt == pytest.approx(2.0)
    assert (lat - 42.0) * 111_195 == pytest.approx(1000.0, rel=1e-3)
    assert o.geodetic_to_ned(lat, lon, alt) == pytest.approx((1000.0, -500.0, 3.0), abs=1e-6)


def test_invalid_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="north_m and east_m"):
        Target(north_m=1.0)
    with pytest.raises(ValueError, match="dt_s"):
        make().step(-1.0)
    with pytest.raises(Exception, match="max_speed_m_s"):
        KinematicVehicle(KinematicLimits(max_speed_m_s=0.0))
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert KinematicVehicle(initial=KinematicState(depth_m=4.0)).state.depth_m == 4.0
