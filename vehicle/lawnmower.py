"""The lawnmower baseline: the paper's 8 preplanned boustrophedon paths.

Each path starts at the centre of the map and sweeps the quadrant towards one
of the 4 corners in lanes parallel to one of the 2 axes (4 x 2 = 8 paths),
``lane_spacing`` cells apart, one cell per step. It ignores every label: it is
what a survey without a reward model collects in the same time.
"""

from __future__ import annotations

import numpy as np


def lawnmower_path(
    shape: tuple[int, int], corner: tuple[int, int], lanes_along: int, n_steps: int, lane_spacing: int = 5
) -> np.ndarray:
    """(n_steps + 1, 2) int cells from the centre towards ``corner`` (signs (±1, ±1)).

    lanes_along : 0 for lanes parallel to x (north), 1 for lanes parallel to y (east).
    The path stops moving (repeats its last cell) when the quadrant is covered.
    """
    nx, ny = shape
    start = np.array([nx // 2, ny // 2])
    sign = np.array(corner)
    limit = np.where(sign > 0, np.array(shape) - 1, 0)  # the corner's coordinates
    a, b = lanes_along, 1 - lanes_along  # a: along the lane, b: across lanes
    path = [start.copy()]
    pos = start.copy()
    forward = True  # lanes alternate away from / back to the centre line
    while len(path) <= n_steps:
        lane_end = limit[a] if forward else start[a]
        while pos[a] != lane_end and len(path) <= n_steps:
            pos[a] += sign[a] if forward else -sign[a]
            path.append(pos.copy())
        forward = not forward
        moved = False
        for _ in range(lane_spacing):
            if pos[b] == limit[b] or len(path) > n_steps:
                break
            pos[b] += sign[b]
            path.append(pos.copy())
            moved = True
        if not moved:  # quadrant covered
            break
    while len(path) <= n_steps:
        path.append(pos.copy())
    return np.array(path[: n_steps + 1])


def lawnmower_paths(shape: tuple[int, int], n_steps: int, lane_spacing: int = 5) -> list[np.ndarray]:
    """The 8 paths: corners (+,+), (+,-), (-,+), (-,-) x lanes along x or y."""
    return [
        lawnmower_path(shape, corner, along, n_steps, lane_spacing)
        for corner in ((1, 1), (1, -1), (-1, 1), (-1, -1))
        for along in (0, 1)
    ]
