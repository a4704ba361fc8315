"""The simulated autopilot's parameters: a small set that really drives the kinematics.

Theory of operation: :class:`ParamStore` holds named float parameters
(MAVLink ``MAV_PARAM_TYPE_REAL32``, names <= 16 characters) with ranges and
units. :meth:`ParamStore.set` validates a new value and returns whether it
took; the autopilot core answers every PARAM_SET with a PARAM_VALUE carrying
the value now in force (the old one if the new one was refused), as the
parameter protocol specifies. The core re-reads the store after each change,
so a PARAM_SET changes the vehicle's behaviour on the next step.

Invariant: every stored value is finite and within its spec's [min, max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamSpec:
    name: str
    default: float
    min: float
    max: float
    units: str
    description: str


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        name="CRB_SPEED_MAX", default=1.5, min=0.05, max=10.0, units="m/s", description="maximum horizontal speed"
    ),
    ParamSpec(
        name="CRB_TURN_RATE", default=30.0, min=1.0, max=360.0, units="deg/s", description="maximum turn (yaw) rate"
    ),
    ParamSpec(
        name="CRB_DEPTH_RATE",
        default=0.5,
        min=0.01,
        max=5.0,
        units="m/s",
        description="maximum vertical rate of the depth hold",
    ),
    ParamSpec(
        name="CRB_WP_RADIUS",
        default=1.0,
        min=0.05,
        max=100.0,
        units="m",
        description="mission waypoint acceptance radius (used when an item's param2 is 0)",
    ),
    ParamSpec(
        name="CRB_GUID_TMO",
        default=3.0,
        min=0.1,
        max=60.0,
        units="s",
        description="guided velocity setpoints older than this are dropped (vehicle holds)",
    ),
    ParamSpec(
        name="CRB_BATT_IDLE", default=5.0, min=0.0, max=1000.0, units="%/h", description="battery drain when stationary"
    ),
    ParamSpec(
        name="CRB_BATT_SPEED",
        default=10.0,
        min=0.0,
        max=1000.0,
        units="%/h per m/s",
        description="additional battery drain per m/s of speed",
    ),
    ParamSpec(
        name="CRB_BATT_ARM_MIN",
        default=5.0,
        min=0.0,
        max=100.0,
        units="%",
        description="arming is refused below this battery level",
    ),
)


class ParamStore:
    """Ordered named parameters (index = position in ``specs``)."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS, overrides: dict[str, float] | None = None) -> None:
        self.specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        for s in specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter name {s.name!r} is longer than MAVLink's 16 characters")
        self._values = [s.default for s in specs]
        for name, value in (overrides or {}).items():
            if not self.set(name, value):
                spec = self.spec(name)
                raise ValueError(
                    f"parameter {name}: {value!r} outside [{spec.min}, {spec.max}]"
                    if spec
                    else f"unknown parameter {name!r}"
                )

    def __len__(self) -> int:
        return len(self.specs)

    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def spec(self, name: str) -> ParamSpec | None:
        i = self._index.get(name)
        return None if i is None else self.specs[i]

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def by_index(self, index: int) -> tuple[str, float] | None:
        if 0 <= index < len(self.specs):
            return self.specs[index].name, self._values[index]
        return None

    def set(self, name: str, value: float) -> bool:
        """Set ``name`` to ``value``; False (and unchanged) if unknown, non-finite or out of range."""
        i = self._index.get(name)
        if i is None:
            return False
        try:
            value = float(value)
        except (TypeError, ValueError):
            return False
        spec = self.specs[i]
        if not math.isfinite(value) or not spec.min <= value <= spec.max:
            return False
        self._values[i] = value
        return True
