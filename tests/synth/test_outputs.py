"""Output pieces on known inputs: UV rasterization, displacement maps, expressions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from physeme.synth.expression import EXPRESSION_PRESETS, expression_vector
from physeme.synth.outputs import (
    TexelMap,
    cylindrical_uv,
    read_displacement_map,
    write_displacement_maps,
)

SQUARE_UV = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
SQUARE = np.array([[0, 1, 2], [0, 2, 3]])


def test_rasterized_linear_field_is_reproduced_exactly() -> None:
    texels = TexelMap.rasterize(SQUARE_UV, SQUARE, np.ones(4), size=17)
    assert len(texels.texels) == 17 * 17  # the square covers the whole map
    values = np.column_stack([SQUARE_UV[:, 0], SQUARE_UV[:, 1], SQUARE_UV.sum(axis=1)])
    rgb, alpha = texels.image(values)
    assert alpha.min() == 1.0
    u = np.linspace(0, 1, 17)
    # Row 0 is the top (v = 1); column j is u_j.
    np.testing.assert_allclose(rgb[0, :, 0], u, atol=1e-6)
    np.testing.assert_allclose(rgb[:, 0, 1], u[::-1], atol=1e-6)
    np.testing.assert_allclose(rgb[..., 2], rgb[..., 0] + rgb[..., 1], atol=1e-6)


def test_outer_surface_wins_where_triangles_overlap() -> None:
    uv = np.vstack([SQUARE_UV, SQUARE_UV])
    triangles = np.vstack([SQUARE, SQUARE + 4])
    radius = np.array([1.0] * 4 + [2.0] * 4)  # the second square is outside the first
    texels = TexelMap.rasterize(uv, triangles, radius, size=9)
    values = np.vstack([np.zeros((4, 3)), np.ones((4, 3))])
    rgb, _ = texels.image(values)
    np.testing.assert_allclose(rgb, 1.0)


def test_displacement_maps_round_trip(tmp_path: Path) -> None:
    texels = TexelMap.rasterize(SQUARE_UV, SQUARE, np.ones(4), size=8)
    rest = np.zeros((4, 3))
    frames = np.stack([rest, rest + [1.0, -2.0, 0.5]])
    paths = write_displacement_maps(tmp_path, texels, frames, rest)
    assert [p.name for p in paths] == ["disp_0000.exr", "disp_0001.exr"]
    rgb, alpha = read_displacement_map(paths[1])
    assert rgb.dtype == np.float32 and alpha.min() == 1.0
    np.testing.assert_allclose(rgb.reshape(-1, 3), np.tile([1.0, -2.0, 0.5], (64, 1)))
    np.testing.assert_allclose(read_displacement_map(paths[0])[0], 0.0)


def test_cylindrical_uv_spans_the_unit_square() -> None:
    angle = np.linspace(-1.2, 1.2, 50)
    points = np.column_stack(
        [80 * np.sin(angle), np.linspace(-50, 100, 50), 80 * np.cos(angle)]
    )
    uv = cylindrical_uv(points)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    assert np.all(np.diff(uv[:, 0]) > 0)  # left to right around the face


GENERATED = ["zygomaticus_major_l", "zygomaticus_major_r", "corrugator_l", "procerus"]


def test_expression_presets_and_mappings() -> None:
    smile = expression_vector("smile", GENERATED)
    assert smile.tolist() == [0.55, 0.55, 0.0, 0.0]
    one_side = expression_vector(
        {"zygomaticus_major_l": 0.4, "procerus": 0.2}, GENERATED
    )
    assert one_side.tolist() == [0.4, 0.0, 0.0, 0.2]
    # A fitted expression relaxes some muscles below their tone.
    relaxed = expression_vector({"corrugator_l": -0.2, "procerus": 0.1}, GENERATED)
    assert relaxed.tolist() == [0.0, 0.0, -0.2, 0.1]
    assert set(EXPRESSION_PRESETS) >= {"smile", "frown"}


#: Names as an imported ICT face drives them: fans in fascicles, sphincters in parts.
FASCICLES = [
    "zygomaticus_major_1_l",
    "zygomaticus_major_2_l",
    "zygomaticus_major_1_r",
    "levator_labii_superioris_3_1_l",
    "levator_labii_superioris_3_2_l",
    "levator_labii_superioris_4_1_l",
    "orbicularis_oculi_2_l",
    "procerus_1",
    "procerus_2",
    "risorius_l",
]


def test_expressions_reach_every_fascicle_of_a_muscle() -> None:
    smile = expression_vector("smile", FASCICLES)
    assert smile.tolist() == [0.55, 0.55, 0.55, 0.0, 0.0, 0.0, 0.15, 0.0, 0.0, 0.15]
    # Parts along a fascicle belong to it and to the muscle.
    surprise = expression_vector("surprise", FASCICLES)
    assert surprise.tolist() == [0.0, 0.0, 0.0, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0]
    mapping = {
        "zygomaticus_major_l": 0.4,
        "zygomaticus_major_1_r": 0.3,
        "levator_labii_superioris_3_l": 0.25,
        "procerus": 0.2,
    }
    assert expression_vector(mapping, FASCICLES).tolist() == [
        0.4, 0.4, 0.3, 0.25, 0.25, 0.0, 0.0, 0.2, 0.2, 0.0
    ]  # fmt: skip
    # A fascicle's number is not a muscle of its own name's prefix.
    with pytest.raises(ValueError, match="does not have"):
        expression_vector({"zygomaticus": 0.3}, FASCICLES)


@pytest.mark.parametrize(
    ("expression", "message"),
    [("grin", "unknown expression"), ({"nasalis": 0.3}, "does not have"),
     ({"procerus": 1.5}, r"expected \[-1, 1\]"),
     ({"procerus": -1.2}, r"expected \[-1, 1\]")],
)  # fmt: skip
def test_bad_expressions_are_clear_errors(expression: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        expression_vector(expression, GENERATED)  # type: ignore[arg-type]
