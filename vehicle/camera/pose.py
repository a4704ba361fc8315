"""Where an image was taken: the vehicle's pose history, interpolated at the image's time.

Theory of operation
-------------------
The vehicle process sees every position report of the autopilot (LOCAL_POSITION_NED,
heading from ATTITUDE), stamped on arrival with its own mission clock. It appends
each new one to a :class:`PoseHistory` (a bounded window, ``window_s`` seconds). A real
camera answers a query with the image and its *age*: the mission seconds between the
moment it was taken and the moment of the reply, measured on the camera's own clock
(see :class:`shared.messages.CameraImage`). So the time of taking on the vehicle's
clock is::

    taken_s = reply_s - age_s        reply_s ~ the moment the query was sent

and no two processes' clocks need to agree (each measures a duration on its own);
the error is the query's one-way transit and the camera's time to answer
(milliseconds on the vehicle LAN).

:meth:`PoseHistory.at` interpolates linearly between the two reports around
``taken_s`` (heading along the shorter arc), or extrapolates from the last two
reports for at most ``max_lead_s`` past the newest (the autopilot reports at a few Hz,
so a fresh image is usually newer than the newest report). :func:`camera_point`
moves the point from the autopilot's reference to the camera (``forward_m`` ahead,
``right_m`` to starboard, rotated by the heading).

Refusals, each a :class:`PoseRefused` with a ``reason`` the caller counts:
``no_pose`` (no report yet), ``before_history`` (older than the oldest report kept),
``after_history`` (newer than the newest by more than ``max_lead_s``), ``pose_gap``
(the two reports around it are more than ``max_gap_s`` apart: the autopilot was not
heard, so where the vehicle was is a guess).

Invariants: pure (no clock, no I/O); stamps strictly increase (a report not newer
than the last one is ignored and counted in :attr:`PoseHistory.stale`); at most
``window_s`` of history beyond the newest report is kept.
"""

from __future__ import annotations

import bisect
import collections
import math
from dataclasses import dataclass

__all__ = ["Pose", "PoseHistory", "PoseRefused", "camera_point", "REFUSAL_REASONS"]

REFUSAL_REASONS = ("no_pose", "before_history", "after_history", "pose_gap")


class PoseRefused(Exception):
    """No pose for that time; ``reason`` is one of :data:`REFUSAL_REASONS`."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


@dataclass(frozen=True, slots=True, kw_only=True)
class Pose:
    stamp_s: float
    north_m: float
    east_m: float
    depth_m: float = 0.0
    heading_rad: float = 0.0


def _wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


class PoseHistory:
    """A window of pose reports; ``at(t)`` is the interpolated pose at mission time ``t``."""

    def __init__(self, *, window_s: float = 120.0, max_gap_s: float = 2.0, max_lead_s: float = 0.5) -> None:
        for name, v in (("window_s", window_s), ("max_gap_s", max_gap_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a number > 0, got {v!r}")
        if not (isinstance(max_lead_s, (int, float)) and math.isfinite(max_lead_s) and max_lead_s >= 0):
            raise ValueError(f"max_lead_s: must be a number >= 0, got {max_lead_s!r}")
        self.window_s, self.max_gap_s, self.max_lead_s = float(window_s), float(max_gap_s), float(max_lead_s)
        self._poses: collections.deque[Pose] = collections.deque()
        self._stamps: collections.deque[float] = collections.deque()
        self.stale = 0  # reports not newer than the last one (ignored)

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def span_s(self) -> tuple[float, float] | None:
        """(oldest, newest) stamps kept, or None when empty."""
        return (self._stamps[0], self._stamps[-1]) if self._poses else None

    def add(self, pose: Pose) -> None:
        """Append a report; older than ``window_s`` before it are forgotten."""
        if not all(math.isfinite(v) for v in (pose.stamp_s, pose.north_m, pose.east_m, pose.depth_m, pose.heading_rad)):
            self.stale += 1
            return
        if self._stamps and pose.stamp_s <= self._stamps[-1]:
            self.stale += 1
            return
        self._poses.append(pose)
        self._stamps.append(pose.stamp_s)
        horizon = pose.stamp_s - self.window_s
        while len(self._stamps) > 2 and self._stamps[1] <= horizon:  # keep one report at or before the horizon
            self._poses.popleft()
            self._stamps.popleft()

    def at(self, t_s: float) -> Pose:
        """The pose at mission time ``t_s``; :class:`PoseRefused` saying why there is none."""
        if not self._poses:
            raise PoseRefused("no_pose", "no position report from the autopilot yet")
        if not math.isfinite(t_s):
            raise PoseRefused("no_pose", f"image time {t_s!r} is not a number")
        first, last = self._stamps[0], self._stamps[-1]
        if t_s < first:
            raise PoseRefused(
                "before_history",
                f"image taken at {t_s:.2f} s, before the oldest pose kept ({first:.2f} s; window {self.window_s:g} s)",
            )
        if t_s > last:
            lead = t_s - last
            if lead > self.max_lead_s:
                raise PoseRefused(
                    "after_history",
                    f"image taken at {t_s:.2f} s, {lead:.2f} s after the newest "
                    f"pose (at most {self.max_lead_s:g} s is extrapolated)",
                )
            if len(self._poses) == 1:
                p = self._poses[-1]
                return Pose(
                    stamp_s=t_s, north_m=p.north_m, east_m=p.east_m, depth_m=p.depth_m, heading_rad=p.heading_rad
                )
            a, b = self._poses[-2], self._poses[-1]
            if b.stamp_s - a.stamp_s > self.max_gap_s:
                raise PoseRefused(
                    "pose_gap",
                    f"the last two poses are {b.stamp_s - a.stamp_s:.1f} s apart "
                    f"(more than {self.max_gap_s:g} s): cannot extrapolate",
                )
            return _lerp(a, b, t_s)
        i = bisect.bisect_right(self._stamps, t_s)  # stamps[i-1] <= t < stamps[i]  (or t == last)
        if i >= len(self._poses):
            return self._poses[-1]
        a, b = self._poses[i - 1], self._poses[i]
        if b.stamp_s - a.stamp_s > self.max_gap_s:
            raise PoseRefused(
                "pose_gap",
                f"no pose between {a.stamp_s:.2f} s and {b.stamp_s:.2f} s "
                f"(more than {self.max_gap_s:g} s) around the image at {t_s:.2f} s",
            )
        return _lerp(a, b, t_s)


def _lerp(a: Pose, b: Pose, t_s: float) -> Pose:
    """Linear between ``a`` and ``b`` (``t_s`` may lie past ``b``: extrapolation); heading on the short arc."""
    u = (t_s - a.stamp_s) / (b.stamp_s - a.stamp_s)
    return Pose(
        stamp_s=t_s,
        north_m=a.north_m + u * (b.north_m - a.north_m),
        east_m=a.east_m + u * (b.east_m - a.east_m),
        depth_m=a.depth_m + u * (b.depth_m - a.depth_m),
        heading_rad=_wrap(a.heading_rad + u * _wrap(b.heading_rad - a.heading_rad)),
    )


def camera_point(pose: Pose, *, forward_m: float = 0.0, right_m: float = 0.0) -> tuple[float, float]:
    """(north_m, east_m) of a camera mounted ``forward_m`` ahead and ``right_m`` to starboard.

    NED: heading is clockwise from north, so "ahead" is (cos h, sin h) and "starboard" (-sin h, cos h).
    """
    c, s = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    return (pose.north_m + forward_m * c - right_m * s, pose.east_m + forward_m * s + right_m * c)
