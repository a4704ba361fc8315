"""The grid every process shares: which cell a position lies in, and where a cell's centre is.

Arrays are indexed ``[ix, iy]`` (``ix`` north, ``iy`` east). Cell ``(ix, iy)`` is centred at local NED
``(ix * c, iy * c)`` with ``c = cell_size_m``; a position lies in cell ``(round(north_m / c),
round(east_m / c))`` (Python's ``round``: an exact half goes to the even cell). The world file
(:mod:`shared.world_file`), the simulator, the camera node and the vehicle's survey area
(:class:`shared.survey.SurveyArea`, the same grid moved to an origin) all compute with these functions,
never their own arithmetic. No imports beyond the standard library: ``--help`` can load it.
"""

from __future__ import annotations

import math

from corobot.shared.errors import ConfigError

__all__ = ["check_cell_size", "cell_of", "ned_of", "in_map", "centre_cell"]


def check_cell_size(cell_size_m: float) -> float:
    """``cell_size_m`` as a float; ConfigError naming ``cell_size_m`` unless finite and > 0."""
    try:
        c = float(cell_size_m)
    except (TypeError, ValueError):
        raise ConfigError("cell_size_m", f"must be a finite number > 0, got {cell_size_m!r}") from None
    if not (math.isfinite(c) and c > 0):
        raise ConfigError("cell_size_m", f"must be a finite number > 0, got {cell_size_m!r}")
    return c


def cell_of(north_m: float, east_m: float, cell_size_m: float) -> tuple[int, int]:
    """Local NED metres -> the cell ``(ix, iy)`` containing it (may be outside the map)."""
    c = check_cell_size(cell_size_m)
    if not (math.isfinite(north_m) and math.isfinite(east_m)):
        raise ValueError(f"position must be finite, got north={north_m!r}, east={east_m!r}")
    return int(round(north_m / c)), int(round(east_m / c))


def ned_of(ix: float, iy: float, cell_size_m: float) -> tuple[float, float]:
    """Cell ``(ix, iy)`` (or continuous cell coordinates) -> local NED ``(north_m, east_m)`` of its centre."""
    c = check_cell_size(cell_size_m)
    return ix * c, iy * c


def in_map(ix: int, iy: int, shape: tuple[int, int]) -> bool:
    """True if cell ``(ix, iy)`` lies on a map of ``shape = (nx, ny)`` cells."""
    return 0 <= ix < shape[0] and 0 <= iy < shape[1]


def centre_cell(shape: tuple[int, int]) -> tuple[int, int]:
    """The map's centre cell ``(nx // 2, ny // 2)`` (where the sim starts the vehicle by default)."""
    return int(shape[0]) // 2, int(shape[1]) // 2
