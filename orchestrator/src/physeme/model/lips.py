"""The lips' opening, measured on the skin: is the mouth closed (a p, b, m) or open?

At rest the generated face's lips are apart by a slit (the mouth opening) around the
``stomion`` landmark. :class:`LipGap` takes the skin vertices of the central lip rims
at rest — within ``half_width_mm`` of the midline, within ``band_mm`` above and below
the stomion, on the front of the face — splits them into upper and lower lip by their
rest height, and measures per frame

    gap = lowest upper-rim vertex height − highest lower-rim vertex height  (mm),

signed: 0 is lips just touching, negative is the lips passing through each other
(possible without contact), positive an open mouth.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclasses.dataclass(frozen=True)
class LipGap:
    """The central lip rims of a model, as node indices.

    Attributes:
        upper_nodes: Model nodes of the upper lip's rim.
        lower_nodes: Model nodes of the lower lip's rim.
        rest_gap_mm: The gap at the rest shape.
    """

    upper_nodes: IntArray
    lower_nodes: IntArray
    rest_gap_mm: float

    @staticmethod
    def of(model: ModelBundle, half_width_mm: float = 5.0, band_mm: float = 4.0) -> LipGap:
        """The rims around the model's ``stomion`` landmark.

        Raises:
            PhysemeError: The model has no stomion landmark or no rim vertices near it.
        """
        landmarks = {lm.name: np.array(lm.position) * 1e3 for lm in model.proto.landmarks}
        if "stomion" not in landmarks:
            raise PhysemeError(f"{model.path}: no 'stomion' landmark, so no lip gap")
        stomion = landmarks["stomion"]
        skin = np.unique(model.skin_triangles)
        rest = model.nodes_m[skin] * 1e3
        near = (
            (np.abs(rest[:, 0] - stomion[0]) <= half_width_mm)
            & (np.abs(rest[:, 1] - stomion[1]) <= band_mm)
            & (rest[:, 2] >= stomion[2] - band_mm)
        )
        upper = skin[near & (rest[:, 1] > stomion[1])]
        lower = skin[near & (rest[:, 1] < stomion[1])]
        if len(upper) == 0 or len(lower) == 0:
            raise PhysemeError(f"{model.path}: no lip rim vertices within {band_mm} mm of stomion")
        gap = LipGap(upper.astype(np.int64), lower.astype(np.int64), 0.0)
        return dataclasses.replace(gap, rest_gap_mm=float(gap.gap_mm(model.nodes_m * 1e3)[0]))

    def gap_mm(self, nodes_mm: FloatArray) -> FloatArray:
        """(F,) the gap of each frame of (F, N, 3) or one (N, 3) node positions, mm."""
        x = nodes_mm if nodes_mm.ndim == 3 else nodes_mm[None]
        result: FloatArray = x[:, self.upper_nodes, 1].min(axis=1) - x[:, self.lower_nodes, 1].max(
            axis=1
        )
        return result

    def on_skin(self, skin_node_ids: IntArray) -> LipGap:
        """The same rims indexed into a skin-only vertex array (sorted ``skin_node_ids``),
        so :meth:`gap_mm` takes (F, V, 3) skin positions."""
        upper = np.searchsorted(skin_node_ids, self.upper_nodes)
        lower = np.searchsorted(skin_node_ids, self.lower_nodes)
        if not (
            np.array_equal(skin_node_ids[upper], self.upper_nodes)
            and np.array_equal(skin_node_ids[lower], self.lower_nodes)
        ):
            raise PhysemeError("the lip rim nodes are not all skin vertices")
        return LipGap(upper.astype(np.int64), lower.astype(np.int64), self.rest_gap_mm)
