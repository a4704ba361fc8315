"""A pure kinematic vehicle: where a simulated submarine is, and how it gets where it is told.

Theory of operation
-------------------
The vehicle is a *unicycle* in the horizontal plane plus an independent
vertical axis:

* horizontally it has a heading ``heading_rad`` (0 = north, +pi/2 = east) and a
  forward speed; it can only move along its heading. The heading changes at
  most ``max_turn_rate_rad_s`` and the speed is capped by ``max_speed_m_s``.
  While the heading error to the goal is large the vehicle slows down
  (speed scaled by ``cos(error)``, zero beyond 90 degrees) so it turns on the
  spot rather than swinging wide;
* vertically it approaches the depth target at most ``max_vertical_rate_m_s``
  (depth hold); depth is clamped to be >= 0 (it cannot fly).

What it steers towards is a :class:`Target`: a horizontal position (``north_m``
/ ``east_m``), or a horizontal velocity (``vn_m_s`` / ``ve_m_s``), optionally a
depth (or vertical velocity) and a yaw to face once stationary. ``None`` means
"hold": stop where you are. The vehicle does not know about waypoints,
missions or acceptance radii; the autopilot core feeds it the current target.

:meth:`KinematicVehicle.step` integrates ``dt`` seconds (explicit Euler, with
sub-steps of at most ``max_substep_s`` so large ``dt`` stays well behaved and
overshoot is impossible: the last stretch snaps onto the goal). It reads no
clock and draws no random numbers: the same targets and ``dt`` give the same
trajectory bit for bit.

Geodesy: :class:`GeoOrigin` converts local NED metres to latitude/longitude with
the flat-earth model of :mod:`shared.geodesy` (the one the vehicle's MAVLink
adapter uses too; its accuracy is stated there): exact inverses of each other,
which is what a simulator and its clients need.

Battery: a linear drain, ``idle_drain_pct_per_h`` plus
``drain_pct_per_h_per_m_s`` times speed, voltage interpolated linearly
between ``empty_voltage_v`` and ``full_voltage_v``.

Invariants: ``0 <= battery_pct <= 100``; ``depth_m >= 0``; heading in
``(-pi, pi]``; speed in ``[0, max_speed_m_s]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from corobot.shared import geodesy
from corobot.shared.errors import ConfigError
from corobot.shared.geodesy import EARTH_RADIUS_M


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@dataclass(frozen=True, slots=True, kw_only=True)
class KinematicLimits:
    max_speed_m_s: float = 1.5
    max_turn_rate_rad_s: float = math.radians(30.0)
    max_vertical_rate_m_s: float = 0.5
    max_substep_s: float = 0.05

    def validate(self) -> None:
        for name in ("max_speed_m_s", "max_turn_rate_rad_s", "max_vertical_rate_m_s", "max_substep_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class BatteryModel:
    capacity_mah: float = 20_000.0
    full_voltage_v: float = 16.8
    empty_voltage_v: float = 13.2
    idle_drain_pct_per_h: float = 5.0
    drain_pct_per_h_per_m_s: float = 10.0

    def validate(self) -> None:
        if not self.capacity_mah > 0:
            raise ConfigError("capacity_mah", f"must be > 0, got {self.capacity_mah!r}")
        if not self.full_voltage_v > self.empty_voltage_v > 0:
            raise ConfigError("full_voltage_v", "must be > empty_voltage_v > 0")
        if self.idle_drain_pct_per_h < 0 or self.drain_pct_per_h_per_m_s < 0:
            raise ConfigError("idle_drain_pct_per_h", "drain rates must be >= 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class GeoOrigin:
    """Geodetic position of local NED (0, 0, 0). ``alt_m`` is AMSL of the surface (depth 0)."""

    lat_deg: float = 42.3601
    lon_deg: float = -71.0942
    alt_m: float = 0.0

    def validate(self) -> None:
        if not -89.0 <= self.lat_deg <= 89.0:
            raise ConfigError("lat_deg", f"must be in [-89, 89] (flat-earth model), got {self.lat_deg!r}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ConfigError("lon_deg", f"must be in [-180, 180], got {self.lon_deg!r}")

    def ned_to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(north, east, down) metres -> (lat_deg, lon_deg, alt_m AMSL)."""
        return geodesy.ned_to_geodetic(self.lat_deg, self.lon_deg, self.alt_m, north_m, east_m, down_m)

    def geodetic_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) -> (north, east, down) metres; inverse of ned_to_geodetic."""
        return geodesy.geodetic_to_ned(self.lat_deg, self.lon_deg, self.alt_m, lat_deg, lon_deg, alt_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class Target:
    """What to steer towards. Horizontal: position (north/east) or velocity (vn/ve), or neither (stop).

    Vertical: ``depth_m`` (position) or ``vd_m_s`` (velocity, down positive), or neither
    (keep the current depth). ``yaw_rad``: heading to face when not translating.
    """

    north_m: float | None = None
    east_m: float | None = None
    vn_m_s: float | None = None
    ve_m_s: float | None = None
    depth_m: float | None = None
    vd_m_s: float | None = None
    yaw_rad: float | None = None
    speed_m_s: float | None = None  # optional cruise speed cap below max_speed_m_s

    def __post_init__(self) -> None:
        if (self.north_m is None) != (self.east_m is None):
            raise ValueError("a horizontal position target needs both north_m and east_m")
        if (self.vn_m_s is None) != (self.ve_m_s is None):
            raise ValueError("a horizontal velocity target needs both vn_m_s and ve_m_s")
        if self.north_m is not None and self.vn_m_s is not None:
            raise ValueError("give a horizontal position or a velocity target, not both")
        for name in ("north_m", "east_m", "vn_m_s", "ve_m_s", "depth_m", "vd_m_s", "yaw_rad", "speed_m_s"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class KinematicState:
    north_m: float = 0.0
    east_m: float = 0.0
    depth_m: float = 0.0
    heading_rad: float = 0.0
    speed_m_s: float = 0.0  # forward (horizontal) speed
    vd_m_s: float = 0.0  # vertical speed, down positive
    yaw_rate_rad_s: float = 0.0
    battery_pct: float = 100.0
    consumed_mah: float = 0.0

    @property
    def vn_m_s(self) -> float:
        return self.speed_m_s * math.cos(self.heading_rad)

    @property
    def ve_m_s(self) -> float:
        return self.speed_m_s * math.sin(self.heading_rad)


class KinematicVehicle:
    """Integrates a :class:`KinematicState` towards a :class:`Target`. See the module doc."""

    def __init__(
        self,
        limits: KinematicLimits | None = None,
        battery: BatteryModel | None = None,
        initial: KinematicState | None = None,
    ) -> None:
        self.limits = limits or KinematicLimits()
        self.limits.validate()
        self.battery = battery or BatteryModel()
        self.battery.validate()
        self._state = initial or KinematicState()
        self._target: Target | None = None

    # -- inputs -------------------------------------------------------------------------
    @property
    def state(self) -> KinematicState:
        return self._state

    @property
    def target(self) -> Target | None:
        return self._target

    def set_target(self, target: Target | None) -> None:
        self._target = target

    def set_limits(self, limits: KinematicLimits) -> None:
        limits.validate()
        self.limits = limits

    # -- integration --------------------------------------------------------------------
    def step(self, dt_s: float) -> KinematicState:
        """Advance ``dt_s`` seconds (>= 0) and return the new state."""
        if not (dt_s >= 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and >= 0, got {dt_s!r}")
        remaining = dt_s
        while remaining > 1e-12:
            h = min(remaining, self.limits.max_substep_s)
            self._substep(h)
            remaining -= h
        return self._state

    def _substep(self, h: float) -> None:
        s = self._state
        lim = self.limits
        t = self._target or Target()
        max_speed = lim.max_speed_m_s if t.speed_m_s is None else max(0.0, min(lim.max_speed_m_s, t.speed_m_s))

        # Horizontal: desired heading and speed.
        desired_heading: float | None = None
        desired_speed = 0.0
        dist = 0.0
        # Target.__post_init__ makes north/east (and vn/ve) come in pairs; testing both tells mypy so.
        goal_ne = (t.north_m, t.east_m) if t.north_m is not None and t.east_m is not None else None
        if goal_ne is not None:
            dn, de = goal_ne[0] - s.north_m, goal_ne[1] - s.east_m
            dist = math.hypot(dn, de)
            if dist > 1e-6:
                desired_heading = math.atan2(de, dn)
                desired_speed = max_speed
        elif t.vn_m_s is not None and t.ve_m_s is not None:
            v = math.hypot(t.vn_m_s, t.ve_m_s)
            if v > 1e-6:
                desired_heading = math.atan2(t.ve_m_s, t.vn_m_s)
                desired_speed = min(v, max_speed)
        if desired_heading is None and t.yaw_rad is not None:
            desired_heading = t.yaw_rad

        heading = s.heading_rad
        yaw_rate = 0.0
        if desired_heading is not None:
            err = wrap_pi(desired_heading - heading)
            max_turn = lim.max_turn_rate_rad_s * h
            turn = max(-max_turn, min(max_turn, err))
            heading = wrap_pi(heading + turn)
            yaw_rate = turn / h
            # Slow down while pointing away from the goal: turn first, then go.
            desired_speed *= max(0.0, math.cos(wrap_pi(desired_heading - heading)))

        north, east = s.north_m, s.east_m
        if goal_ne is not None and dist > 1e-6:
            step_len = desired_speed * h
            if step_len >= dist:  # arrive exactly; never overshoot
                north, east = goal_ne
                speed = dist / h
            else:
                north += step_len * math.cos(heading)
                east += step_len * math.sin(heading)
                speed = desired_speed
        else:
            north += desired_speed * h * math.cos(heading)
            east += desired_speed * h * math.sin(heading)
            speed = desired_speed

        # Vertical: depth hold at a bounded rate.
        depth = s.depth_m
        vmax = lim.max_vertical_rate_m_s
        if t.depth_m is not None:
            goal = max(0.0, t.depth_m)
            dz = max(-vmax * h, min(vmax * h, goal - depth))
        elif t.vd_m_s is not None:
            dz = max(-vmax, min(vmax, t.vd_m_s)) * h
        else:
            dz = 0.0
        new_depth = max(0.0, depth + dz)
        vd = (new_depth - depth) / h

        # Battery: linear drain with speed.
        b = self.battery
        drain_pct = (b.idle_drain_pct_per_h + b.drain_pct_per_h_per_m_s * (speed + abs(vd))) * h / 3600.0
        battery = max(0.0, s.battery_pct - drain_pct)
        consumed = s.consumed_mah + (s.battery_pct - battery) / 100.0 * b.capacity_mah

        self._state = replace(
            s,
            north_m=north,
            east_m=east,
            depth_m=new_depth,
            heading_rad=heading,
            speed_m_s=min(speed, lim.max_speed_m_s),
            vd_m_s=vd,
            yaw_rate_rad_s=yaw_rate,
            battery_pct=battery,
            consumed_mah=consumed,
        )

    # -- derived quantities -------------------------------------------------------------
    def battery_voltage_v(self) -> float:
        b = self.battery
        return b.empty_voltage_v + (b.full_voltage_v - b.empty_voltage_v) * self._state.battery_pct / 100.0

    def battery_current_a(self) -> float:
        """Present current draw implied by the drain rate (A)."""
        b = self.battery
        s = self._state
        pct_per_h = b.idle_drain_pct_per_h + b.drain_pct_per_h_per_m_s * (s.speed_m_s + abs(s.vd_m_s))
        return pct_per_h / 100.0 * b.capacity_mah / 1000.0


__all__ = [
    "BatteryModel",
    "GeoOrigin",
    "KinematicLimits",
    "KinematicState",
    "KinematicVehicle",
    "Target",
    "wrap_pi",
    "EARTH_RADIUS_M",
]
