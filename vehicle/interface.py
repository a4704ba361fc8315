"""The vehicle interface: how the executive's shell talks to whatever moves the robot.

Theory of operation: the mission shell asks the vehicle where it is
(:meth:`VehicleInterface.state`), tells it where to go next
(:meth:`VehicleInterface.goto`) or to stop (:meth:`VehicleInterface.hold`), and
pumps it with :meth:`VehicleInterface.step` once per loop turn. Nothing here
blocks. Implementations: the MAVLink adapter (an autopilot, simulated or real)
and the in-process kinematic stand-in used by experiments. Positions are local
NED metres relative to the mission origin; the executive's grid cells map to
metres through ``cell_size_m`` (north = +x cell index, east = +y cell index).

Lifecycle: construct (pure config) -> ``setup()`` -> loop of ``step(now)`` ->
``shutdown()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleState:
    stamp_s: float
    north_m: float
    east_m: float
    depth_m: float = 0.0
    heading_rad: float = 0.0
    speed_m_s: float = 0.0
    armed: bool = False
    mode: str = "UNKNOWN"
    link_ok: bool = True  # False while the autopilot's heartbeat is lost


class VehicleInterface(Protocol):
    def setup(self) -> None:
        """Connect, wait for the vehicle, arm and enter a guided mode."""

    def step(self, now_s: float) -> None:
        """Non-blocking pump: read what arrived, resend what is unacknowledged."""

    def state(self) -> VehicleState | None:
        """Latest known state, or None before the first report."""

    def goto(self, waypoints_ned_m: Sequence[tuple[float, float]]) -> None:
        """Fly through these (north_m, east_m) points in order; replaces any previous plan."""

    def hold(self) -> None:
        """Stop and keep station (safe hold)."""

    def shutdown(self) -> None:
        """Release the vehicle and close connections."""
