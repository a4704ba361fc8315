"""The survey area: the grid of cells the vehicle explores, in metres.

Theory of operation: a learned observation model knows no world file, only
where it is to look. :class:`SurveyArea` is that: ``nx`` x ``ny`` square
cells of ``cell_size_m``, cell ``(ix, iy)`` centred at local NED
``(origin_north_m + ix * c, origin_east_m + iy * c)`` -- the grid of
:mod:`shared.grid` (whose origin is 0, 0), computed by its functions. A position lies in cell
``(round((north_m - origin_north_m) / c), round((east_m - origin_east_m) / c))``;
the area covers ``nx * c`` by ``ny * c`` metres (:attr:`SurveyArea.extent_m`),
half a cell either side of the outer cell centres.

No heavy imports: every process and ``corobot --help`` can load it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from corobot.shared.errors import ConfigError
from corobot.shared.grid import cell_of, in_map, ned_of


@dataclass(frozen=True, slots=True, kw_only=True)
class SurveyArea:
    nx: int  # cells north
    ny: int  # cells east
    cell_size_m: float
    origin_north_m: float = 0.0  # NED position of cell (0, 0)'s centre
    origin_east_m: float = 0.0

    def validate(self) -> None:
        for name in ("nx", "ny"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(name, f"must be a whole number of cells >= 1, got {value!r}")
        if not (
            isinstance(self.cell_size_m, (int, float)) and math.isfinite(self.cell_size_m) and self.cell_size_m > 0
        ):
            raise ConfigError("cell_size_m", f"must be a finite number > 0, got {self.cell_size_m!r}")
        for name in ("origin_north_m", "origin_east_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigError(name, f"must be a finite number, got {value!r}")

    @property
    def shape(self) -> tuple[int, int]:
        """``(nx, ny)`` in cells."""
        return self.nx, self.ny

    @property
    def origin_m(self) -> tuple[float, float]:
        """``(north_m, east_m)`` of cell (0, 0)'s centre."""
        return float(self.origin_north_m), float(self.origin_east_m)

    @property
    def extent_m(self) -> tuple[float, float]:
        """``(north_m, east_m)`` size of the area: ``nx * cell_size_m`` by ``ny * cell_size_m``."""
        return self.nx * self.cell_size_m, self.ny * self.cell_size_m

    def cell_of(self, north_m: float, east_m: float) -> tuple[int, int]:
        """Local NED metres -> the cell containing it (may be outside the area)."""
        return cell_of(north_m - self.origin_north_m, east_m - self.origin_east_m, self.cell_size_m)

    def position_cells(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Local NED metres -> continuous cell coordinates (cell centres at whole numbers)."""
        c = self.cell_size_m
        return (north_m - self.origin_north_m) / c, (east_m - self.origin_east_m) / c

    def ned_of(self, ix: float, iy: float) -> tuple[float, float]:
        """Cell (or continuous cell coordinates) -> local NED metres of its centre."""
        north_m, east_m = ned_of(ix, iy, self.cell_size_m)
        return self.origin_north_m + north_m, self.origin_east_m + east_m

    def contains(self, ix: int, iy: int) -> bool:
        return in_map(ix, iy, self.shape)


#: Largest survey area, cells: the vehicle's maps of it (topics per cell, predictions, visits) must fit in
#: an embedded computer's memory; 10^6 cells of 8 topics are 64 MB a map.
MAX_AREA_CELLS = 1_000_000


def parse_area(text: str) -> tuple[int, int]:
    """``"100x100"`` (or ``"100"`` for a square) -> ``(nx, ny)``; ValueError saying what is wrong."""
    parts = str(text).strip().lower().split("x")
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise ValueError(f"expected NXxNY cells, e.g. 100x100, got {text!r}")
    try:
        nx, ny = (int(p.strip()) for p in parts)
    except ValueError:
        raise ValueError(f"expected NXxNY whole numbers of cells, e.g. 100x100, got {text!r}") from None
    if nx < 1 or ny < 1:
        raise ValueError(f"expected at least 1 cell each way, got {text!r}")
    if nx * ny > MAX_AREA_CELLS:
        raise ValueError(
            f"{nx}x{ny} is {nx * ny:,} cells; at most {MAX_AREA_CELLS:,} (e.g. 1000x1000): the "
            f"vehicle keeps several maps of the area in memory (use larger --cell-size-m)"
        )
    return nx, ny


def parse_origin(text: str) -> tuple[float, float]:
    """``"N,E"`` metres -> ``(north_m, east_m)``; ValueError saying what is wrong."""
    parts = str(text).split(",")
    if len(parts) != 2:
        raise ValueError(f"expected N,E in metres, e.g. 0,0, got {text!r}")
    try:
        n, e = (float(p.strip()) for p in parts)
    except ValueError:
        raise ValueError(f"expected N,E numbers in metres, e.g. -100,50, got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise ValueError(f"expected finite N,E metres, got {text!r}")
    return n, e
