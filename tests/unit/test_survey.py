"""shared/survey.py: the survey area a learned vehicle is given instead of a world file."""

import pytest

from corobot.shared.errors import ConfigError
from corobot.shared.survey import SurveyArea, parse_area, parse_origin


def test_geometry_is_the_grid_by_hand_and_moves_with_the_origin():
    area = SurveyArea(nx=100, ny=50, cell_size_m=2.0)
    assert area.shape == (100, 50) and area.extent_m == (200.0, 100.0) and area.origin_m == (0.0, 0.0)
    for (ix, iy), ned in [((0, 0), (0.0, 0.0)), ((3, 7), (6.0, 14.0)), ((99, 49), (198.0, 98.0))]:
        assert area.ned_of(ix, iy) == ned
    # round half to even: 3.0 / 2 = 1.5 -> 2, 5.0 / 2 = 2.5 -> 2; -0.9 / 2 -> -0 (cell 0)
    for (n, e), cell in [
        ((0.9, 1.1), (0, 1)),
        ((3.0, 5.0), (2, 2)),
        ((-0.9, 97.0), (0, 48)),
        ((199.0, 98.9), (100, 49)),
    ]:
        assert area.cell_of(n, e) == cell
    shifted = SurveyArea(nx=100, ny=50, cell_size_m=2.0, origin_north_m=-100.0, origin_east_m=40.0)
    assert shifted.ned_of(0, 0) == (-100.0, 40.0) and shifted.ned_of(3, 7) == (-94.0, 54.0)
    assert shifted.cell_of(-94.0, 54.0) == (3, 7) and shifted.position_cells(-95.0, 55.0) == (2.5, 7.5)
    assert shifted.contains(99, 49) and not shifted.contains(100, 0) and not shifted.contains(0, -1)
    assert shifted.extent_m == area.extent_m


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(nx=0, ny=5, cell_size_m=1.0), "nx"),
        (dict(nx=5, ny=2.5, cell_size_m=1.0), "ny"),
        (dict(nx=5, ny=5, cell_size_m=0.0), "cell_size_m"),
        (dict(nx=5, ny=5, cell_size_m=float("inf")), "cell_size_m"),
        (dict(nx=5, ny=5, cell_size_m=1.0, origin_east_m=float("nan")), "origin_east_m"),
    ],
)
def test_validate_names_the_field(kwargs, field):
    with pytest.raises(ConfigError) as info:
        SurveyArea(**kwargs).validate()
    assert info.value.field == field


def test_area_is_frozen_slotted_and_keyword_only():
    area = SurveyArea(nx=2, ny=3, cell_size_m=1.5)
    with pytest.raises(AttributeError):
        area.nx = 4
    with pytest.raises(TypeError):
        SurveyArea(2, 3, 1.5)
    assert not hasattr(area, "__dict__")


def test_parse_area_and_origin():
    assert parse_area("100x100") == (100, 100)
    assert parse_area(" 40X60 ") == (40, 60)
    assert parse_area("32") == (32, 32)
    for bad in ("100x", "x10", "10x10x10", "0x5", "ax5", ""):
        with pytest.raises(ValueError, match="100x100|at least 1 cell"):
            parse_area(bad)
    assert parse_origin("-100,50.5") == (-100.0, 50.5)
    for bad in ("1", "1,2,3", "a,b", "nan,0"):
        with pytest.raises(ValueError, match="N,E"):
            parse_origin(bad)


def test_shared_survey_has_no_heavy_imports():
    import subprocess
    import sys

    code = "import sys, shared.survey; print(any(m in sys.modules for m in ('numpy', 'scipy', 'sklearn')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
