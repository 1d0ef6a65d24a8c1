"""The generated face: a valid closed surface, anatomy where an atlas puts it, deterministic."""

from __future__ import annotations

import itertools
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from physeme.model.generate import (
    CORNER_RADII_MM,
    MOUTH_HALF_WIDTH,
    X_HALF_WIDTH,
    Y_BOTTOM,
    Y_TOP,
    bone_height,
    build_surface,
    generate_face,
    skin_height,
    surface_spacing_for,
)
from physeme.model.spec import REGIONS, AnatomySpec

#: The generated face's regions: held, free and skin (it has no sliding surfaces).
GENERATED_REGIONS = ("skin", "bone_fixed", "bone_jaw", "cavity")


@pytest.fixture(scope="module")
def spec_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("face")
    generate_face(out, target_tets=20000, seed=3)
    return out


@pytest.mark.parametrize("spacing", [6.0, 3.0])
def test_surface_is_a_closed_consistently_oriented_manifold(spacing: float) -> None:
    surface = build_surface(spacing)
    directed = Counter()
    for a, b, c in surface.faces:
        for edge in ((a, b), (b, c), (c, a)):
            directed[edge] += 1
    # Closed and consistently oriented: every directed edge once, its reverse once.
    assert all(count == 1 for count in directed.values())
    assert all((b, a) in directed for (a, b) in directed)
    v = surface.vertices
    f = surface.faces
    signed_volume = (
        np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    )
    assert 150e3 < signed_volume < 300e3  # mm³: outward normals, a face-sized shell
    # Genus 1 (the mouth slit goes through): V − E + F = 2 − 2g = 0.
    edges = len(directed) // 2
    assert len(v) - edges + len(f) == 0
    assert set(np.unique(surface.regions)) == {
        REGIONS.index(r) for r in GENERATED_REGIONS
    }


def test_flesh_thickness_matches_tissue_depth_tables() -> None:
    def depth(x: float, y: float) -> float:
        xs, ys = np.array([x]), np.array([y])
        return float(skin_height(xs, ys)[0] - bone_height(xs, ys)[0])

    assert 4 <= depth(0, 95) <= 7  # forehead ≈ 5
    assert 15 <= depth(0, 10) <= 25  # upper lip ≈ 12 + the lip's own fullness
    assert 9 <= depth(0, -38) <= 14  # chin ≈ 11
    assert 17 <= depth(50, -4) <= 24  # buccal ≈ 20–25
    assert 5 <= depth(45, 45) <= 12  # cheek over the zygoma ≈ 7
    xs, ys = np.meshgrid(np.linspace(-68, 68, 40), np.linspace(-54, 110, 40))
    assert (skin_height(xs, ys) - bone_height(xs, ys)).min() >= 4.0


def test_spec_has_the_atlas_muscles_markers_and_jaw(spec_dir: Path) -> None:
    spec = AnatomySpec.model_validate(
        json.loads((spec_dir / "anatomy.json").read_text())
    )
    names = {m.name for m in spec.muscles}
    assert len(spec.muscles) >= 30
    for base in (
        "zygomaticus_major",
        "zygomaticus_minor",
        "levator_labii_superioris",
        "levator_labii_superioris_alaeque_nasi",
        "levator_anguli_oris",
        "risorius",
        "buccinator",
        "depressor_anguli_oris",
        "depressor_labii_inferioris",
        "mentalis",
        "platysma",
        "masseter",
        "frontalis",
        "corrugator",
        "orbicularis_oculi",
    ):
        assert {f"{base}_l", f"{base}_r"} <= names, base
    oris = [n for n in names if n.startswith("orbicularis_oris")]
    assert len(oris) >= 4
    # Left and right muscles mirror each other across x = 0.
    by_name = {m.name: m for m in spec.muscles}
    for name in names:
        if name.endswith("_l"):
            # A fan's fibres mirror in reverse order; compare the middle one.
            fibers_l, fibers_r = by_name[name].fibers, by_name[name[:-2] + "_r"].fibers
            left = np.array(fibers_l[len(fibers_l) // 2])
            right = np.array(fibers_r[len(fibers_r) // 2])
            np.testing.assert_allclose(left * [-1, 1, 1], right, atol=1e-9)
    # Every fibre point lies inside the flesh, away from its cut rim and the mouth.
    for muscle in spec.muscles:
        for fiber in muscle.fibers:
            p = np.array(fiber)
            assert np.all(np.abs(p[:, 0]) < X_HALF_WIDTH - 1.0), muscle.name
            assert np.all((p[:, 1] > Y_BOTTOM + 1.0) & (p[:, 1] < Y_TOP - 1.0)), (
                muscle.name
            )
            in_mouth = (np.abs(p[:, 0]) < MOUTH_HALF_WIDTH) & (np.abs(p[:, 1]) < 1.5)
            assert not in_mouth.any(), muscle.name
            assert np.all(p[:, 2] > bone_height(p[:, 0], p[:, 1]) - 1e-9), muscle.name
            assert np.all(p[:, 2] < skin_height(p[:, 0], p[:, 1]) + 1e-9), muscle.name
    # The zygomaticus major runs from the cheekbone down and in to the mouth corner.
    zyg = np.array(by_name["zygomaticus_major_l"].fibers[1])
    assert zyg[0, 1] > zyg[-1, 1] + 20 and zyg[0, 0] > zyg[-1, 0]
    assert abs(zyg[-1, 0] - MOUTH_HALF_WIDTH) < 3 and abs(zyg[-1, 1]) < 3

    markers = np.array([m.position for m in spec.markers])
    assert 200 <= len(markers) <= 300
    distances = np.linalg.norm(markers[:, None] - markers[None], axis=2)
    np.fill_diagonal(distances, np.inf)
    nearest = distances.min(axis=1)
    assert np.median(nearest) == pytest.approx(8.5, abs=1.5)
    assert nearest.min() > 5.0
    rigid = markers[[m.rigid for m in spec.markers]]
    assert len(rigid) >= 6
    assert (
        np.linalg.matrix_rank(rigid - rigid.mean(axis=0), tol=1.0) == 3
    )  # not coplanar
    assert rigid[:, 1].min() > 40  # forehead, temples, nose bridge only
    assert spec.jaw.tmj_axis_point[2] < 20  # the TMJ is far behind the face


def test_surface_obj_groups_every_face(spec_dir: Path) -> None:
    lines = (spec_dir / "surface.obj").read_text().splitlines()
    groups = [line.split()[1] for line in lines if line.startswith("g ")]
    assert set(groups) == set(GENERATED_REGIONS)
    first_face = next(i for i, line in enumerate(lines) if line.startswith("f "))
    assert lines[first_face - 1].startswith("g ")


def test_generation_is_deterministic_and_resolution_dependent(tmp_path: Path) -> None:
    generate_face(tmp_path / "a", target_tets=20000, seed=3)
    generate_face(tmp_path / "b", target_tets=20000, seed=3)
    for name in ("anatomy.json", "surface.obj"):
        assert (tmp_path / "a" / name).read_bytes() == (
            tmp_path / "b" / name
        ).read_bytes()
    assert surface_spacing_for(100_000) < surface_spacing_for(10_000)


@pytest.mark.parametrize("spacing", [9.0, 6.1, 3.7])
def test_every_spacing_meshes_the_same_face(spacing: float) -> None:
    """Any spacing (not only divisors of the half-mouth) gives the same outline:
    the rectangle [−68, 68] × [−54, 110] with its corners rounded, the mouth
    corners at x = ±25 on the row y = 0, and the same skin and bone heights."""
    surface = build_surface(spacing)
    v = surface.vertices
    x, y = v[:, 0], v[:, 1]
    assert np.abs(x).max() == pytest.approx(X_HALF_WIDTH)
    assert y.min() == pytest.approx(Y_BOTTOM) and y.max() == pytest.approx(Y_TOP)
    # Nothing in the corner squares lies outside the quarter circles.
    for radius, cy in (
        (CORNER_RADII_MM["bottom"], Y_BOTTOM + CORNER_RADII_MM["bottom"]),
        (CORNER_RADII_MM["top"], Y_TOP - CORNER_RADII_MM["top"]),
    ):
        centre_x = X_HALF_WIDTH - radius
        corner = (np.abs(x) > centre_x) & (np.sign(y - cy) == np.sign(cy - 28))
        r = np.hypot(np.abs(x[corner]) - centre_x, y[corner] - cy)
        assert r.max() <= radius + 1e-9 and r.max() > radius - 1e-6
    for corner_x in (-MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH):
        assert np.any(np.hypot(x - corner_x, y) < 1e-9)
    half = len(v) // 2
    np.testing.assert_allclose(v[:half, 2], skin_height(x[:half], y[:half]))
    np.testing.assert_allclose(v[half:, 2], bone_height(x[half:], y[half:]))
    # Mirror-symmetric about x = 0.
    mirrored = {tuple(np.round(p * [-1, 1, 1], 6)) for p in v}
    assert mirrored == {tuple(np.round(p, 6)) for p in v}


def test_spacing_follows_the_target_continuously() -> None:
    targets = [5_000, 10_000, 20_000, 30_000, 60_000, 100_000, 300_000]
    spacings = [surface_spacing_for(t) for t in targets]
    assert all(a > b for a, b in itertools.pairwise(spacings))
    assert len(build_surface(6.0).vertices) < len(build_surface(5.6).vertices)
    with pytest.raises(ValueError):
        build_surface(0.0)
