"""The in-process kinematic stand-in used by experiments: one cell per step.

It implements :class:`vehicle.interface.VehicleInterface` so the experiment
runner drives it exactly as the vehicle process drives an autopilot: ``goto``
a plan, ``step`` once per mission step, read ``state``. Each ``step`` moves the
vehicle to the next waypoint of its plan (waypoints are one cell apart, so that
is one cell per step) and takes the heading of that leg.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

from corobot.vehicle.interface import VehicleState


class GridVehicle:
    def __init__(self, north_m: float, east_m: float, heading_rad: float) -> None:
        self._state = VehicleState(
            stamp_s=0.0, north_m=north_m, east_m=east_m, heading_rad=heading_rad, armed=True, mode="GUIDED"
        )
        self._plan: deque[tuple[float, float]] = deque()

    def setup(self) -> None:
        pass

    def shutdown(self) -> None:
        pass

    def state(self) -> VehicleState:
        return self._state

    def goto(self, waypoints_ned_m: Sequence[tuple[float, float]]) -> None:
        self._plan = deque((float(n), float(e)) for n, e in waypoints_ned_m)

    def hold(self) -> None:
        self._plan.clear()

    def step(self, now_s: float) -> None:
        s = self._state
        if self._plan:
            north, east = self._plan.popleft()
            heading = (
                math.atan2(east - s.east_m, north - s.north_m)
                if (north, east) != (s.north_m, s.east_m)
                else s.heading_rad
            )
            self._state = VehicleState(
                stamp_s=now_s, north_m=north, east_m=east, heading_rad=heading, armed=True, mode="GUIDED"
            )
        else:
            self._state = VehicleState(
                stamp_s=now_s, north_m=s.north_m, east_m=s.east_m, heading_rad=s.heading_rad, armed=True, mode="GUIDED"
            )
