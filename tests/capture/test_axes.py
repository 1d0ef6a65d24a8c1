"""Axis maps and units."""

from __future__ import annotations

import numpy as np
import pytest
from physeme.capture import AxisMap, MarkerTake, mm_per_unit, to_model_axes


def test_axis_map_permutes_and_flips() -> None:
    axis_map = AxisMap(" X, z ,-y")
    assert axis_map.spec == "x,z,-y"
    np.testing.assert_array_equal(axis_map.apply(np.array([1.0, 2.0, 3.0])), [1.0, 3.0, -2.0])
    assert axis_map.is_rotation
    assert not AxisMap("x,y,-z").is_rotation
    assert AxisMap("x,y,z").is_identity


def test_composition_and_inverse() -> None:
    a, b = AxisMap("y,-x,z"), AxisMap("x,z,-y")
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(a.then(b).apply(p), b.apply(a.apply(p)))
    assert a.then(AxisMap("-y,x,z")).is_identity


@pytest.mark.parametrize("spec", ["x,y", "x,x,z", "x,y,w", "--x,y,z", "x,y,z,x"])
def test_bad_specs_are_refused(spec: str) -> None:
    with pytest.raises(ValueError, match="must name each of x, y, z once"):
        AxisMap(spec)


def test_units() -> None:
    assert mm_per_unit("mm") == 1.0
    assert mm_per_unit(" M ") == 1000.0
    assert mm_per_unit("centimetres") == 10.0
    with pytest.raises(ValueError, match="unknown length unit 'ft'"):
        mm_per_unit("ft")


def test_to_model_axes_records_the_chain(small_take: MarkerTake) -> None:
    once = to_model_axes(small_take, AxisMap("x,z,-y"))
    twice = to_model_axes(once, AxisMap("x,-z,y"))
    assert once.axes == "x,z,-y" and twice.axes == "x,y,z"
    np.testing.assert_array_equal(twice.positions, small_take.positions)
    np.testing.assert_array_equal(once.positions[..., 2], -small_take.positions[..., 1])
