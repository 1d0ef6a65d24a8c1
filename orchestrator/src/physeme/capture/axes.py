"""Length units and axis conventions: from a file's lab frame to the model's frame."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from physeme.capture.take import MarkerTake

#: Millimetres per unit, for the unit names capture files use (lower case).
_MM_PER_UNIT: dict[str, float] = {
    "mm": 1.0,
    "millimeter": 1.0,
    "millimeters": 1.0,
    "millimetre": 1.0,
    "millimetres": 1.0,
    "cm": 10.0,
    "centimeter": 10.0,
    "centimeters": 10.0,
    "centimetre": 10.0,
    "centimetres": 10.0,
    "m": 1000.0,
    "meter": 1000.0,
    "meters": 1000.0,
    "metre": 1000.0,
    "metres": 1000.0,
}

_AXES = ("x", "y", "z")


def mm_per_unit(unit: str) -> float:
    """Millimetres per ``unit`` ("mm", "cm", "m" or their spelled-out names).

    Raises:
        ValueError: The unit is not a length unit this module knows.
    """
    key = unit.strip().lower()
    if key not in _MM_PER_UNIT:
        raise ValueError(f"unknown length unit {unit!r} (known: mm, cm, m)")
    return _MM_PER_UNIT[key]


def canonical_unit(unit: str) -> str:
    """The short name ("mm", "cm" or "m") of a known length unit."""
    return {1.0: "mm", 10.0: "cm", 1000.0: "m"}[mm_per_unit(unit)]


@dataclasses.dataclass(frozen=True)
class AxisMap:
    """A signed permutation of axes, e.g. ``"x,z,-y"``: new x = old x, new y = old z,
    new z = −old y.

    A map with an odd number of sign flips and swaps is a reflection: it changes the
    handedness of the frame (see :attr:`is_rotation`).

    Attributes:
        spec: The canonical text form, three comma-separated signed axis names.
    """

    spec: str = "x,y,z"

    def __post_init__(self) -> None:
        parts = [p.strip().lower() for p in self.spec.split(",")]
        sources = [p.lstrip("+-") for p in parts]
        if (
            len(parts) != 3
            or sorted(sources) != list(_AXES)
            or any(p.count("-") + p.count("+") > 1 for p in parts)
        ):
            raise ValueError(
                f"axis map {self.spec!r} must name each of x, y, z once with an optional sign, "
                "e.g. 'x,z,-y'"
            )
        canonical = ",".join(("-" if p.startswith("-") else "") + s for p, s in zip(parts, sources))
        object.__setattr__(self, "spec", canonical)

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The 3 × 3 signed permutation M with new = M @ old."""
        m = np.zeros((3, 3))
        for row, part in enumerate(self.spec.split(",")):
            m[row, _AXES.index(part.lstrip("-"))] = -1.0 if part.startswith("-") else 1.0
        return m

    @property
    def is_identity(self) -> bool:
        """True for ``"x,y,z"``."""
        return self.spec == "x,y,z"

    @property
    def is_rotation(self) -> bool:
        """True when the map keeps handedness (determinant +1)."""
        return bool(np.linalg.det(self.matrix) > 0)

    def apply(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Maps points (..., 3) to the new axes; NaN stays NaN."""
        return np.asarray(points, dtype=np.float64) @ self.matrix.T

    def then(self, other: AxisMap) -> AxisMap:
        """The map that applies ``self`` first, then ``other``."""
        m = other.matrix @ self.matrix
        parts = []
        for row in m:
            col = int(np.flatnonzero(row)[0])
            parts.append(("-" if row[col] < 0 else "") + _AXES[col])
        return AxisMap(",".join(parts))


def to_model_axes(take: MarkerTake, axis_map: AxisMap) -> MarkerTake:
    """Re-expresses a take's positions in new axes; ``take.axes`` records the whole chain.

    Args:
        take: The take, positions in its current axes.
        axis_map: From the take's current axes to the model's.

    Returns:
        A new take with positions ``axis_map.apply(take.positions)``, millimetres.
    """
    return dataclasses.replace(
        take,
        positions=axis_map.apply(take.positions),
        axes=AxisMap(take.axes).then(axis_map).spec,
    )
