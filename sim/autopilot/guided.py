"""GUIDED-mode setpoints: SET_POSITION_TARGET_* messages turned into a kinematic
:class:`~sim.autopilot.kinematics.Target`.

Theory of operation
-------------------
A setpoint names a position, a velocity or both, per axis, and its
``type_mask`` says which fields to *ignore* (MAVLink's convention: a set bit
means "ignore"). Horizontally a position wins over a velocity; vertically a
depth wins over a vertical rate; a yaw is used when its bit is clear. An axis
the setpoint leaves unset keeps the vehicle where it is (station horizontally,
current depth vertically), so a depth-only setpoint does not make it drift.

Frames: LOCAL_NED (north, east, down from the origin), LOCAL_OFFSET_NED
(relative to the vehicle now), GLOBAL / GLOBAL_INT (AMSL altitude) and
GLOBAL_RELATIVE_ALT(_INT) (altitude relative to home, the surface), converted
with the flat-earth :class:`~sim.autopilot.kinematics.GeoOrigin`. Anything else, or a
non-finite field, is logged and dropped: a setpoint never raises.

Pure functions; whether the vehicle is in GUIDED, and how long a velocity
setpoint lasts (``CRB_GUID_TMO``), is the core's business.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from corobot.sim.autopilot.kinematics import GeoOrigin, KinematicState, Target, wrap_pi

log = logging.getLogger(__name__)

TYPEMASK_X, TYPEMASK_Y, TYPEMASK_Z = 1, 2, 4
TYPEMASK_VX, TYPEMASK_VY, TYPEMASK_VZ = 8, 16, 32
TYPEMASK_YAW = 1024

Vector = tuple[float, float, float]


def local_ned_position(msg: Any, here: KinematicState) -> Vector | None:
    """SET_POSITION_TARGET_LOCAL_NED's position as local NED metres, or None (logged) for an unsupported frame."""
    if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
        return (msg.x, msg.y, msg.z)
    if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
        return (here.north_m + msg.x, here.east_m + msg.y, here.depth_m + msg.z)
    log.info(
        "SET_POSITION_TARGET_LOCAL_NED frame %d unsupported (use LOCAL_NED or LOCAL_OFFSET_NED)", msg.coordinate_frame
    )
    return None


def global_int_position(msg: Any, origin: GeoOrigin) -> Vector | None:
    """SET_POSITION_TARGET_GLOBAL_INT's position as local NED metres, or None (logged) for an unsupported frame."""
    if msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
        alt_amsl = msg.alt
    elif msg.coordinate_frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        alt_amsl = origin.alt_m + msg.alt
    else:
        log.info("SET_POSITION_TARGET_GLOBAL_INT frame %d unsupported", msg.coordinate_frame)
        return None
    return origin.geodetic_to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, alt_amsl)


def guided_target(mask: int, pos: Vector | None, vel: Vector, yaw: float, here: KinematicState) -> Target | None:
    """The target a setpoint asks for (see the module docstring), or None (logged) if it asks for nothing usable.

    ``pos``: local NED metres (None: no position fields); ``vel``: m/s NED; ``yaw``: radians.
    """
    values = [*(pos or (0.0, 0.0, 0.0)), *vel, yaw]
    if not all(math.isfinite(v) for v in values):
        log.info("position target with non-finite fields ignored")
        return None
    t: dict[str, float] = {}
    use_pos_xy = pos is not None and not mask & (TYPEMASK_X | TYPEMASK_Y)
    use_vel_xy = not mask & (TYPEMASK_VX | TYPEMASK_VY)
    if use_pos_xy and pos is not None:  # use_pos_xy implies a pos; the second test says so to mypy
        t.update(north_m=pos[0], east_m=pos[1])
    elif use_vel_xy:
        t.update(vn_m_s=vel[0], ve_m_s=vel[1])
    if pos is not None and not mask & TYPEMASK_Z:
        t["depth_m"] = max(0.0, pos[2])
    elif not mask & TYPEMASK_VZ:
        t["vd_m_s"] = vel[2]
    if not mask & TYPEMASK_YAW:
        t["yaw_rad"] = wrap_pi(yaw)
    if not t:
        log.info("position target with every supported field ignored (type_mask 0x%x): dropped", mask)
        return None
    if "north_m" not in t and "vn_m_s" not in t:
        t.update(north_m=here.north_m, east_m=here.east_m)  # keep station horizontally
    if "depth_m" not in t and "vd_m_s" not in t:
        t["depth_m"] = here.depth_m
    return Target(**t)


def is_velocity_target(target: Target) -> bool:
    """Does the target steer by a velocity on some axis (so it expires after ``CRB_GUID_TMO``)?"""
    return target.vn_m_s is not None or target.vd_m_s is not None
