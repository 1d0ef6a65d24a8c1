"""The ICT-FaceKit import and fit-shape: a valid model on ICT vertices, and fits of the
real expression shapes (`../shared/data/ict-facekit`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from physeme.errors import PhysemeError
from physeme.model.bundle import read_bundle
from physeme.model.fit import combined_target_mm, fit_shape
from physeme.model.generate import muscles as template_muscles
from physeme.model.ict import (
    FACE_VERTICES,
    ICT_MUSCLES,
    INTRAORAL_PRESSURES,
    LANDMARK_VERTICES,
    PASSIVE_STRESS_FRACTION,
    IctError,
    IctOptions,
    build_ict_face,
    fascicle_name,
    fascicles,
    ict_muscles,
    import_ict,
    marker_name,
    marker_vertex_ids,
    read_obj,
    read_obj_vertices,
    split_along,
)
from physeme.model.spec import REGIONS, AnatomySpec, Muscle
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from physeme.worker.forward import build_forward_request, run_forward

PHYSEME = Path(sys.executable).parent / "physeme"
#: The expression shapes the issue names; each must be explained to at least 0.7.
SHAPES = ("jawOpen", "mouthClose", "mouthPucker", "mouthSmile_L", "mouthStretch_L")
TETS = 27000  # the size the fit table was measured at
#: Shapes this model does not yet explain to 0.7 (measured with this module's model,
#: `explained` in brackets). Strict: a shape that reaches 0.7 fails here until it is
#: taken off the list.
SHORT_OF_GOAL: dict[str, str] = {
    "mouthClose": "lips closed over an open jaw: alone it lifts the lower lip 31 mm "
    "through the upper teeth (the teeth stay), which no jaw or muscle state reaches [0.46]; "
    "over jawOpen (fit-shape --add, as a rig combines them) the target keeps the lower lip "
    "3 mm above its rest (jawOpen drops it 35 mm) while the chin drops 22 mm, and the fit "
    "trades one for the other, the jaw opened 8° [0.53]; the same at --weight 0.5 [0.64], "
    "at 0.3 (lips sealed over a jaw opened 6°) [0.73]",
}


def _case(shape: str) -> object:
    if shape in SHORT_OF_GOAL:
        return pytest.param(
            shape,
            marks=pytest.mark.xfail(
                strict=True,
                raises=AssertionError,
                reason=f"{shape}: {SHORT_OF_GOAL[shape]}",
            ),
        )
    return shape


@pytest.fixture(scope="module")
def imported(ict_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ict")
    import_ict(ict_dir, root / "bundle", target_tets=TETS, spec_dir=root / "spec")
    return root / "bundle"


def test_import_writes_a_valid_model_on_ict_vertices(
    imported: Path, ict_dir: Path
) -> None:
    spec_dir = imported.parent / "spec"
    spec = AnatomySpec.model_validate(
        json.loads((spec_dir / "anatomy.json").read_text())
    )
    neutral = read_obj_vertices(ict_dir / "generic_neutral_mesh.obj")

    # The flesh surface: closed, consistently oriented, every region present.
    vertices, polygons = read_obj(spec_dir / "surface.obj")
    faces = np.array(polygons)
    directed = Counter(
        (int(a), int(b))
        for f in faces
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))
    )
    assert all(count == 1 for count in directed.values())
    assert all((b, a) in directed for (a, b) in directed)
    groups = {
        line.split()[1]
        for line in (spec_dir / "surface.obj").read_text().splitlines()
        if line.startswith("g ")
    }
    assert groups == set(REGIONS)

    # Every skin vertex of the spec is an ICT face vertex at its ICT position (mm).
    sidecar = json.loads((spec_dir / "ict.json").read_text())
    ids = np.array(sidecar["skin_vertex_ict_ids"])
    real = ids >= 0
    assert real.sum() > 500 and (ids[real] < FACE_VERTICES[1]).all()
    np.testing.assert_allclose(
        vertices[: len(ids)][real], neutral[ids[real]], atol=1e-5
    )
    assert set(LANDMARK_VERTICES) <= set(ids[real].tolist())

    model = read_bundle(imported)
    assert 0.5 * TETS < len(model.tets) < 3 * TETS

    # The template's 39 muscles, then the ICT face's own (both sides), each fan driven
    # as one fascicle per fibre, each with tets, and last the intraoral pressure (no
    # tets: it pushes on the mouth's free surface).
    # Seven fibres across each fan, three across the brow's (its coarse mesh resolves
    # no more) and the upper lid's levator, five across the narrow mentalis and
    # incisivi, one along the small depressor septi.
    def across(name: str) -> range:
        if name.startswith(
            ("corrugator", "frontalis", "procerus", "levator_palpebrae")
        ):
            return range(1, 4)
        if name.startswith(("mentalis", "incisivus")):
            return range(1, 6)
        if name.startswith("depressor_septi"):
            return range(1, 2)
        return range(1, 8)

    # As for the template's muscles: a muscle of one fibre keeps its own name.
    def fascicles_of(name: str, side: str, numbers: range) -> list[str]:
        if len(numbers) == 1:
            return [name]
        return [fascicle_name(name, side, k) for k in numbers]

    # The sphincters' segments, of one fibre each, in parts along them: the
    # orbicularis oris' in four, the orbicularis oculi's ring in two.
    def along(name: str) -> range:
        if name.startswith("orbicularis_oris"):
            return range(1, 5)
        if name.startswith("orbicularis_oculi"):
            return range(1, 3)
        return range(1, 2)

    def parts_of(m: Muscle) -> list[str]:
        numbers = along(m.name) if len(m.fibers) == 1 else across(m.name)
        return fascicles_of(m.name, m.side, numbers)

    # The upper lip's levators (with the alaeque nasi) and the zygomatici in two along
    # each fascicle.
    def parts_of_fan(m: Muscle) -> list[str]:
        fan = parts_of(m)
        if not m.name.startswith(("levator_labii_superioris", "zygomaticus")):
            return fan
        return [fascicle_name(f, m.side, k) for f in fan for k in range(1, 3)]

    fibre_muscles = [name for m in template_muscles() for name in parts_of_fan(m)] + [
        name
        for ict in ICT_MUSCLES
        for side, suffix in (("left", "l"), ("right", "r"))
        for name in fascicles_of(f"{ict}_{suffix}", side, across(ict))
    ]
    assert len(fibre_muscles) == 341
    assert "levator_labii_superioris_alaeque_nasi_4_1_l" in fibre_muscles
    assert "zygomaticus_minor_7_2_r" in fibre_muscles
    assert "orbicularis_oris_marginal_upper_4_l" in fibre_muscles
    assert "orbicularis_oculi_2_r" in fibre_muscles
    assert model.muscle_names == fibre_muscles + list(INTRAORAL_PRESSURES)
    counts = np.bincount(
        model.tet_muscle[model.tet_muscle >= 0], minlength=len(model.muscle_names)
    )
    fibre = len(fibre_muscles)
    # Every fascicle holds tets; at 27k the narrowest of seven hold one or two, most
    # a dozen or more.
    assert counts[:fibre].min() >= 1, dict(zip(model.muscle_names, counts, strict=True))
    assert np.median(counts[:fibre]) >= 10
    assert (counts[fibre:] == 0).all()
    # The muscles carry their resting tone, the orbicularis oris and its incisivi
    # (which hold the lips closed at rest) the most, the pressures none: a muscle may
    # relax below its tone, down to −tone, and contract up to 1 − tone.
    options = IctOptions()
    lips = [n.startswith(("orbicularis_oris", "incisivus")) for n in fibre_muscles]
    # The orbicularis' segments' parts, the incisivi's fascicles.
    assert sum(lips) == 8 * 4 + 4 * 5
    tones = np.where(
        lips, options.rest_tone_by_prefix["orbicularis_oris"], options.rest_tone
    )
    assert tones.min() > 0 and tones.max() > tones.min()
    np.testing.assert_array_equal(model.rest_tones[:fibre], tones)
    np.testing.assert_array_equal(model.rest_tones[fibre:], 0.0)
    np.testing.assert_allclose(model.activation_lower, -model.rest_tones)
    np.testing.assert_allclose(model.activation_upper, 1.0 - model.rest_tones)
    # The muscles are stronger than the template's (muscle_stress_scale, the mentalis
    # twice that), not stiffer in stretch: their passive fibre curve stays the
    # template muscle's.
    assert options.muscle_stress_scale > 1
    assert options.muscle_stress_by_prefix == {"mentalis": 2.0}
    for muscle in model.proto.muscles[:fibre]:
        extra = 2.0 if muscle.name.startswith("mentalis") else 1.0
        assert muscle.passive_stress_pa == pytest.approx(
            PASSIVE_STRESS_FRACTION
            * options.passive_stress_scale
            * muscle.sigma_max_pa
            / (options.muscle_stress_scale * extra)
        )
    assert all(m.passive_stress_pa == 0 for m in model.proto.muscles[fibre:])
    # Each pressure pushes on its own half of the mouth's free inner surface.
    for name, sign in zip(INTRAORAL_PRESSURES, (1.0, -1.0), strict=True):
        muscle = model.proto.muscles[model.muscle_names.index(name)]
        corners = np.asarray(muscle.pressure_triangles).reshape(-1, 3)
        assert len(corners) > 100
        assert (sign * model.nodes_m[corners, 0].mean(axis=1) > 0).all()
    # Markers: at ICT vertices, named by their ids, exactly at the neutral vertex.
    marker_ids = marker_vertex_ids(model.marker_names)
    assert len(marker_ids) >= 150
    assert [marker_name(int(i)) for i in marker_ids] == model.marker_names
    np.testing.assert_allclose(
        model.marker_positions_m() * 1e3, neutral[marker_ids], atol=1e-4
    )
    assert not model.marker_rigid.any()  # the targets are in the head frame already
    # Fixed (maxilla, cranium) above the jaw-driven mandible interface, disjoint.
    assert len(np.intersect1d(model.fixed_nodes, model.jaw_nodes)) == 0
    assert len(model.fixed_nodes) > 200 and len(model.jaw_nodes) > 50
    stomion_y = neutral[LANDMARK_VERTICES[62], 1] * 1e-3
    assert np.median(model.nodes_m[model.jaw_nodes, 1]) < stomion_y - 0.01
    assert np.median(model.nodes_m[model.fixed_nodes, 1]) > stomion_y + 0.01
    # The lips' backs rest on the teeth: behind the upper lip the flesh slides on the
    # maxilla, behind the lower lip on the mandible, the bone's normal pointing back
    # into the teeth (the generated face's rule, a free back of the lips, leaves no
    # sliding nodes there). Sliding nodes are free nodes.
    nodes_mm = model.nodes_m * 1e3
    slide = np.asarray(model.proto.slide_nodes, dtype=np.int64)
    normals = np.asarray(model.proto.slide_normals).reshape(-1, 3)
    on_jaw = np.asarray(model.proto.slide_on_jaw, dtype=bool)
    assert len(np.intersect1d(slide, np.r_[model.fixed_nodes, model.jaw_nodes])) == 0
    for landmark, bone in ((51, ~on_jaw), (57, on_jaw)):
        labrale = neutral[LANDMARK_VERTICES[landmark]]
        near = (np.abs(nodes_mm[slide, :2] - labrale[:2]) < (12.0, 10.0)).all(axis=1)
        behind = near & bone
        assert behind.sum() >= 12, (landmark, int(behind.sum()))
        assert (nodes_mm[slide[behind], 2] < labrale[2] - 15.0).all()
        assert (normals[behind, 2] < -0.5).all()
        assert not (near & ~bone).any()  # each lip on its own jaw
    # Beside the nose, over the canine fossa, the flesh slides on the maxilla as well
    # (the upper vestibule reaches under it): sliding nodes lateral to each nostril's
    # base, and none of the skull's held ones.
    slide_on_skull = nodes_mm[slide[~on_jaw]]
    fixed_mm = nodes_mm[model.fixed_nodes]

    def beside_ala(points: np.ndarray, ala: np.ndarray) -> np.ndarray:
        lateral = np.sign(ala[0]) * (points[:, 0] - ala[0])
        return (
            (lateral > 3.0)
            & (lateral < 15.0)
            & (np.abs(points[:, 1] - ala[1] - 3.0) < 8.0)
        )

    for landmark in (31, 35):
        ala = neutral[LANDMARK_VERTICES[landmark]]
        assert beside_ala(slide_on_skull, ala).sum() >= 10, landmark
        assert not beside_ala(fixed_mm, ala).any(), landmark
    # In front of the ears, beside the mouth, the cut rim is held by the skull (the
    # parotid fascia anchors the risorius and the cheek's fascia); below the occlusal
    # level it stays free, so the maxilla's and the mandible's nodes never meet there.
    stomion = neutral[LANDMARK_VERTICES[62]]
    lateral = np.abs(fixed_mm[:, 0]) > 55.0
    beside_mouth = np.abs(fixed_mm[:, 1] - (stomion[1] + 3.0)) < 5.0
    assert (lateral & beside_mouth).sum() >= 8, int((lateral & beside_mouth).sum())
    # The jaw hinge of the ICT rig: behind the face, above the chin.
    hinge = np.array(spec.jaw.tmj_axis_point)
    menton = neutral[LANDMARK_VERTICES[8]]
    assert hinge[2] < menton[2] - 60 and hinge[1] > menton[1] + 40
    with WorkerProcess() as worker:
        loaded = worker.request(pb.LoadModel(path=str(imported))).model_loaded
    assert loaded.tets == len(model.tets) and loaded.markers == len(model.marker_names)


def _moved_markers_mm(bundle: Path, activations: np.ndarray) -> np.ndarray:
    """The markers' displacements (M × 3, mm) from rest at the equilibrium of
    ``activations`` (jaw closed), solved by the worker from the rest state."""
    request = build_forward_request(activations[None], np.zeros((1, 3)))
    with WorkerProcess() as worker:
        worker.request(pb.LoadModel(path=str(bundle)))
        result = run_forward(worker, request)
    assert not result.failed_frames
    solved = result.markers_m[0]
    moved: np.ndarray = (solved - read_bundle(bundle).marker_positions_m()) * 1e3
    return moved


def test_intraoral_pressure_puffs_the_cheeks_and_lips(
    imported: Path, ict_dir: Path
) -> None:
    """The pressure actuators alone (both at 1, IctOptions.intraoral_pressure_pa)
    pushes the cheeks beside the mouth forward, as much on both sides, and the
    forehead hardly."""
    model = read_bundle(imported)
    activations = np.zeros(len(model.muscle_names))
    for name in INTRAORAL_PRESSURES:
        activations[model.muscle_names.index(name)] = 1.0
    moved_mm = _moved_markers_mm(imported, activations)
    rest_mm = model.marker_positions_m() * 1e3
    stomion = read_obj_vertices(ict_dir / "generic_neutral_mesh.obj")[
        LANDMARK_VERTICES[62]
    ]
    x_mm, y_mm = rest_mm[:, 0] - stomion[0], rest_mm[:, 1] - stomion[1]
    around_mouth = (np.abs(x_mm) < 45.0) & (np.abs(y_mm) < 25.0)
    puffs = []
    for side in (1.0, -1.0):
        cheek = around_mouth & (side * x_mm > 15.0)
        assert cheek.sum() >= 5, int(cheek.sum())
        puffs.append(float(np.median(moved_mm[cheek, 2])))
    assert min(puffs) > 0.5, puffs
    assert abs(puffs[0] - puffs[1]) < 0.25 * max(puffs), puffs  # The face is symmetric.
    # The forehead, far from the mouth, follows only a little.
    forehead = y_mm > 70.0
    assert forehead.sum() >= 10
    assert np.abs(moved_mm[forehead]).max() < 0.2 * min(puffs), puffs


def test_the_lids_close_and_open_apart(imported: Path) -> None:
    """The orbicularis oculi's upper part (orbicularis_oculi_1_l, over the upper lid)
    lowers the upper lid's margin as in a blink and does not lift the lower lid; its
    lower part (_2_l) lifts the lower lid's margin as in a squint and leaves the upper
    lid; the levator palpebrae lifts the upper lid (eyes wide) and leaves the lower;
    none moves the other eye."""
    model = read_bundle(imported)
    rest_mm = model.marker_positions_m() * 1e3

    def markers_at(landmarks: slice) -> list[int]:
        """The markers on these Multi-PIE landmarks' vertices (those that carry one)."""
        names = [marker_name(v) for v in LANDMARK_VERTICES[landmarks]]
        return [model.marker_names.index(n) for n in names if n in model.marker_names]

    upper_lid, lower_lid = markers_at(slice(43, 45)), markers_at(slice(46, 48))
    assert upper_lid and lower_lid, "no marker on the left eye's lid margins"
    eye_y = rest_mm[upper_lid + lower_lid, 1].mean()
    other_eye = (rest_mm[:, 0] < -10.0) & (np.abs(rest_mm[:, 1] - eye_y) < 15.0)
    assert other_eye.sum() >= 4

    def rise_mm(*parts: str) -> tuple[float, float, float]:
        """(upper lid's, lower lid's rise; the other eye's largest motion) at the parts'
        full activation."""
        activations = np.zeros(len(model.muscle_names))
        for part in parts:
            k = model.muscle_names.index(part)
            activations[k] = model.activation_upper[k]
        moved = _moved_markers_mm(imported, activations)
        return (
            float(moved[upper_lid, 1].mean()),
            float(moved[lower_lid, 1].mean()),
            float(np.linalg.norm(moved[other_eye], axis=1).max()),
        )

    upper, lower, other = rise_mm("orbicularis_oculi_1_l")
    assert upper < -3.0 and lower < 0.5, (upper, lower)
    assert other < 0.3, other
    upper, lower, other = rise_mm("orbicularis_oculi_2_l")
    assert lower > 2.5 and abs(upper) < 0.3 * lower, (upper, lower)
    assert other < 0.3, other
    upper, lower, other = rise_mm(*(f"levator_palpebrae_{k}_l" for k in (1, 2, 3)))
    assert upper > 2.0 and abs(lower) < 0.3 * upper, (upper, lower)
    assert other < 0.3, other


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_fit_recovers_a_shape_the_model_made(
    imported: Path, ict_dir: Path, tmp_path: Path
) -> None:
    """A target the model can reach exactly (its own forward simulation at known
    activations and jaw, written on the ICT topology; one muscle relaxed below its
    resting tone) is fitted to a fraction of a mm."""
    model = read_bundle(imported)
    activations = np.zeros(len(model.muscle_names))
    for part in (1, 2):  # The whole fascicle.
        activations[model.muscle_names.index(f"zygomaticus_major_3_{part}_l")] = 0.6
    for part in (1, 2, 3, 4):  # The whole segment of the orbicularis.
        name = f"orbicularis_oris_peripheral_lower_{part}_r"
        activations[model.muscle_names.index(name)] = 0.4
    relaxed = model.muscle_names.index("depressor_anguli_oris_3_l")
    activations[relaxed] = 0.5 * model.activation_lower[relaxed]
    jaw = np.array([np.radians(6.0), 0.0, 0.0])
    request = pb.Forward(
        frames=[pb.ForwardInput(activations=activations.tolist(), jaw=jaw.tolist())],
        include_nodes=True,
    )
    with WorkerProcess() as worker:
        worker.request(pb.LoadModel(path=str(imported)))
        replies = list(
            worker.stream(request, is_last=lambda r: r.HasField("forward_done"))
        )
    markers = np.frombuffer(
        replies[0].forward_frame.marker_positions, dtype="<f8"
    ).reshape(-1, 3)
    made_nodes_mm = 1e3 * np.frombuffer(
        replies[0].forward_frame.node_positions, dtype="<f8"
    ).reshape(-1, 3)
    vertices, polygons = read_obj(ict_dir / "generic_neutral_mesh.obj")
    vertices[marker_vertex_ids(model.marker_names)] = markers * 1e2  # m → cm
    target = tmp_path / "made.obj"
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in vertices]
    lines += ["f " + " ".join(str(v + 1) for v in p) for p in polygons]
    target.write_text("\n".join(lines) + "\n")
    fit = fit_shape(imported, target)
    assert fit.displacement_rms_mm > 1.0
    assert fit.rms_mm < 0.1 * fit.displacement_rms_mm and fit.explained > 0.9
    # The flesh on the skull's supports (the upper lip's back, the maxilla above the
    # cheek) slides along the bone and never sinks into it; it may leave it (lift-off).
    # The gap is measured to the support's quadric (the bone's curvature at the node,
    # fem/sliding.h): φ = n·d + ½ dᵀ S d, positive into the bone.
    slide = np.asarray(model.proto.slide_nodes, dtype=np.int64)
    normals = np.asarray(model.proto.slide_normals).reshape(-1, 3)
    on_skull = ~np.asarray(model.proto.slide_on_jaw, dtype=bool)
    assert list(model.proto.slide_lift_off) == [True] * len(slide)
    curvature = (
        np.asarray(model.proto.slide_curvatures).reshape(-1, 3, 3)[on_skull] * 1e-3
    )
    assert np.abs(curvature).max() > 1e-3  # Curved supports: radii under 1 m somewhere.

    def gap_and_slide_mm(nodes_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        moved = nodes_mm[slide[on_skull]] - model.nodes_m[slide[on_skull]] * 1e3
        gap = np.einsum("ij,ij->i", moved, normals[on_skull]) + 0.5 * np.einsum(
            "ij,ijk,ik->i", moved, curvature, moved
        )
        return gap, np.linalg.norm(moved, axis=1)

    made_gap_mm, made_slide_mm = gap_and_slide_mm(made_nodes_mm)
    gap_mm, tangential_mm = gap_and_slide_mm(fit.fit_nodes_mm)
    assert tangential_mm.max() > 0.5
    for gaps, slides in ((made_gap_mm, made_slide_mm), (gap_mm, tangential_mm)):
        assert gaps.max() < 0.02 * slides.max(), (gaps.max(), slides.max())
    # In the made shape most of it stays on the bone (the pull lifts only some of it
    # off), and the fit lifts about as much: other activations reach the same markers
    # (the fit is not unique), so its contact state is compared, not held node by node.
    made_on_bone = np.abs(made_gap_mm) < 0.02 * made_slide_mm.max()
    on_bone = np.abs(gap_mm) < 0.02 * tangential_mm.max()
    assert made_on_bone.mean() > 0.5, made_on_bone.mean()
    assert abs(on_bone.mean() - made_on_bone.mean()) < 0.15, (
        on_bone.mean(),
        made_on_bone.mean(),
    )
    # The reported fit is the equilibrium the inverse solved (the same markers' RMS).
    assert fit.inverse_rms_mm is not None
    assert abs(fit.rms_mm - fit.inverse_rms_mm) < 0.02 + 0.05 * fit.rms_mm
    assert abs(fit.jaw_opening_deg - 6.0) < 1.5


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("shape", [_case(shape) for shape in SHAPES])
def test_fit_shape_explains_the_expression(
    imported: Path, ict_dir: Path, tmp_path: Path, shape: str
) -> None:
    result = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "fit-shape",
            str(imported),
            str(ict_dir / f"{shape}.obj"),
            "--png",
            str(tmp_path / "fit.png"),
            "--output",
            "json",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=900,
    )
    fit = json.loads(result.stdout)
    assert fit["displacement_rms_mm"] > 0.5
    assert fit["explained"] == pytest.approx(
        1 - fit["rms_mm"] / fit["displacement_rms_mm"]
    )
    # The reported fit is the equilibrium the inverse found (its markers' RMS, to the
    # forward solve's tighter tolerance), whatever a solve from rest would reach.
    assert abs(fit["rms_mm"] - fit["inverse_rms_mm"]) < 0.02 + 0.05 * fit["rms_mm"], fit
    assert fit["from_rest"]["explained"] == pytest.approx(
        1 - fit["from_rest"]["rms_mm"] / fit["displacement_rms_mm"]
    )
    assert fit["explained"] >= 0.7, fit
    assert len(fit["activations"]) == 341 + len(INTRAORAL_PRESSURES)
    # Each marker's error, the worst first, adds up to the RMS; the displacements to
    # the shape's.
    errors = fit["marker_errors"]
    assert len(errors) == fit["markers"] and errors[0]["name"].startswith("ict_")
    assert errors[0]["error_mm"] == pytest.approx(fit["max_error_mm"])
    for key, rms in (
        ("error_mm", fit["rms_mm"]),
        ("moved_mm", fit["displacement_rms_mm"]),
    ):
        values = np.array([m[key] for m in errors])
        assert np.sqrt(np.mean(values**2)) == pytest.approx(rms)
    assert (tmp_path / "fit.png").stat().st_size > 50_000


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fit_shape_fits_several_targets_and_reports_the_bad_one(
    imported: Path, ict_dir: Path, tmp_path: Path
) -> None:
    """Several targets in one run: each fitted (its picture in --png-dir), a shape that
    moves no marker reported without a measure, a bad file failed with its reason and
    the others kept; the exit code says one failed."""
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    shapes = [
        ict_dir / "mouthLowerDown_L.obj",
        bad,
        ict_dir / "generic_neutral_mesh.obj",
    ]
    result = subprocess.run(
        [str(PHYSEME), "model", "fit-shape", str(imported), *map(str, shapes)]
        + ["--png-dir", str(tmp_path / "fits"), "--output", "json"],
        capture_output=True,
        text=True,
        check=False,
        timeout=800,
    )
    assert result.returncode == 1, result.stderr
    report = json.loads(result.stdout)
    fits = {Path(f["target"]).stem: f for f in report["fits"]}
    assert list(fits) == ["mouthLowerDown_L", "generic_neutral_mesh"]
    lowered = fits["mouthLowerDown_L"]
    assert lowered["displacement_rms_mm"] > 0.5
    assert lowered["explained"] == pytest.approx(
        1 - lowered["rms_mm"] / lowered["displacement_rms_mm"]
    )
    assert lowered["explained"] > 0.5
    # The neutral moves no marker: no measure (JSON null), not 0 or NaN.
    still = fits["generic_neutral_mesh"]
    assert still["displacement_rms_mm"] < 1e-6 and still["explained"] is None
    assert still["rms_mm"] < 1e-3
    assert [Path(f["target"]) for f in report["failed"]] == [bad]
    assert "3 vertices" in report["failed"][0]["error"]
    assert report["explained"]["mean"] == pytest.approx(lowered["explained"])
    for stem in fits:
        assert (tmp_path / "fits" / f"{stem}-fit.png").stat().st_size > 50_000
        assert Path(fits[stem]["png"]) == tmp_path / "fits" / f"{stem}-fit.png"
    assert not (tmp_path / "fits" / "bad-fit.png").exists()


def test_split_along_cuts_a_fibre_into_consecutive_parts() -> None:
    fibre = [(float(x), 0.5 * x, 3.0) for x in np.linspace(0.0, 22.0, 12)]
    segment = Muscle(
        name="orbicularis_oris_marginal_upper_l",
        side="left",
        radius_mm=2.5,
        fibers=[fibre],
    )
    parts = split_along(segment, 3)
    assert [m.name for m in parts] == [
        f"orbicularis_oris_marginal_upper_{k}_l" for k in (1, 2, 3)
    ]
    pieces = [np.array(m.fibers[0]) for m in parts]
    length = np.hypot(22.0, 11.0)
    for k, piece in enumerate(pieces):
        # Equal lengths along the fibre, on it, each from where the one before ends.
        assert np.linalg.norm(np.diff(piece, axis=0), axis=1).sum() == pytest.approx(
            length / 3
        )
        np.testing.assert_allclose(piece[:, 1], 0.5 * piece[:, 0], atol=1e-12)
        if k:
            np.testing.assert_allclose(piece[0], pieces[k - 1][-1], atol=1e-12)
    np.testing.assert_allclose(pieces[0][0], fibre[0])
    np.testing.assert_allclose(pieces[-1][-1], fibre[-1])
    assert all(
        (m.side, m.radius_mm, m.sigma_max_pa) == ("left", 2.5, segment.sigma_max_pa)
        for m in parts
    )
    assert split_along(segment, 1) == [segment]
    fan = segment.model_copy(update={"fibers": [fibre, fibre]})
    with pytest.raises(IctError, match="only a muscle of one fibre"):
        split_along(fan, 2)


def test_fans_carry_as_many_fibres_as_asked() -> None:
    """A fan of more fibres spans the same width: its outer fibres are the three-fibre
    fan's outer ones and its middle one the middle; the others keep three."""

    def five_across_the_zygomaticus(name: str) -> int:
        return 5 if name == "zygomaticus_major" else 3

    three = {m.name: m for m in template_muscles()}
    five = {m.name: m for m in template_muscles(fan_fibres=five_across_the_zygomaticus)}
    assert three.keys() == five.keys()
    for name, muscle in five.items():
        fibres = [np.array(f) for f in muscle.fibers]
        reference = [np.array(f) for f in three[name].fibers]
        if not name.startswith("zygomaticus_major"):
            assert len(fibres) == len(reference)
            continue
        assert len(fibres) == 5 and len(reference) == 3
        for k, r in ((0, 0), (2, 1), (4, 2)):
            np.testing.assert_allclose(fibres[k], reference[r], atol=1e-9)
        # The added fibres lie between their neighbours, a quarter of the fan apart.
        gaps = [
            np.linalg.norm(fibres[k + 1] - fibres[k], axis=1).mean() for k in range(4)
        ]
        np.testing.assert_allclose(gaps, gaps[0], rtol=0.2)
        assert gaps[0] > 0.5


def test_fascicles_drive_each_fibre_of_a_fan_on_its_own() -> None:
    """The template's fans split into one muscle per fibre, named across the fan with
    the side last, fascicle k on the right the mirror image of fascicle k on the left;
    muscles of one fibre stay as they are."""
    template = template_muscles()
    split = fascicles(template)
    fans = [m for m in template if len(m.fibers) > 1]
    assert len(fans) == 29 and all(len(m.fibers) == 3 for m in fans)
    assert len(split) == len(template) + 2 * len(fans)
    by_name = {m.name: m for m in split}
    assert len(by_name) == len(split)
    assert by_name["orbicularis_oris_marginal_upper_l"] == next(
        m for m in template if m.name == "orbicularis_oris_marginal_upper_l"
    )
    assert [n for n in by_name if n.startswith("procerus")] == [
        "procerus_1",
        "procerus_2",
        "procerus_3",
    ]
    for fan in fans:
        fibres = [
            by_name[fascicle_name(fan.name, fan.side, k)].fibers for k in (1, 2, 3)
        ]
        assert all(len(f) == 1 for f in fibres)
        # The fibres are the fan's own, each once.
        assert sorted(map(str, (f[0] for f in fibres))) == sorted(map(str, fan.fibers))
        part = by_name[fascicle_name(fan.name, fan.side, 2)]
        assert (part.side, part.radius_mm, part.sigma_max_pa) == (
            fan.side,
            fan.radius_mm,
            fan.sigma_max_pa,
        )
    for base in ("zygomaticus_major", "mentalis", "platysma", "frontalis"):
        left = [np.array(by_name[f"{base}_{k}_l"].fibers[0]) for k in (1, 2, 3)]
        right = [np.array(by_name[f"{base}_{k}_r"].fibers[0]) for k in (1, 2, 3)]
        for a, b in zip(left, right, strict=True):
            np.testing.assert_allclose(a * [-1.0, 1.0, 1.0], b, atol=1e-9)
        # Across the fan: the fascicles are apart, not three copies of one line.
        assert np.linalg.norm(left[0] - left[2], axis=1).min() > 2.0
    assert fascicle_name("risorius_r", "right", 3) == "risorius_3_r"
    assert fascicle_name("procerus", "center", 1) == "procerus_1"


def test_whole_muscles_keep_one_drive_per_muscle(ict_dir: Path, tmp_path: Path) -> None:
    face = build_ict_face(ict_dir, tmp_path / "spec", IctOptions(fascicles=False))
    extra = [f"{name}_{side}" for name in ICT_MUSCLES for side in "lr"]
    names = [m.name for m in face.spec.muscles]
    assert names == [m.name for m in template_muscles()] + extra
    # One drive per muscle, all the fan's fibres in it.
    assert [len(m.fibers) for m in face.spec.muscles[:2]] == [
        IctOptions().fan_fibres
    ] * 2


def test_the_coarsest_face_carries_every_fascicle(
    ict_dir: Path, tmp_path: Path
) -> None:
    # Seven fibres across a fan and the split parts are narrower than the coarsest
    # face's tets (~17k): a fascicle crowded out by its neighbours takes the tet
    # nearest its fibre, so the face builds with all of them, each driven.
    coarse = import_ict(ict_dir, tmp_path / "coarse", target_tets=3000)
    model = read_bundle(coarse.bundle_dir)
    fine = build_ict_face(ict_dir, tmp_path / "spec")
    assert model.muscle_names == [m.name for m in fine.spec.muscles] + list(
        INTRAORAL_PRESSURES
    )
    fibre = len(fine.spec.muscles)
    counts = np.bincount(model.tet_muscle[model.tet_muscle >= 0], minlength=fibre)
    assert counts[:fibre].min() >= 1
    assert 0 < (counts[:fibre] == 1).sum() < 0.1 * fibre  # the crowded-out few
    assert len(model.tets) < 20000


def test_combined_target_adds_the_displacements_of_the_added_shapes(
    ict_dir: Path, tmp_path: Path
) -> None:
    neutral = read_obj_vertices(ict_dir / "generic_neutral_mesh.obj")
    jaw = read_obj_vertices(ict_dir / "jawOpen.obj")
    close = read_obj_vertices(ict_dir / "mouthClose.obj")
    np.testing.assert_array_equal(combined_target_mm(ict_dir / "jawOpen.obj"), jaw)
    combined = combined_target_mm(ict_dir / "jawOpen.obj", [ict_dir / "mouthClose.obj"])
    np.testing.assert_allclose(combined, jaw + close - neutral, atol=1e-9)
    moved = np.linalg.norm(close - neutral, axis=1) > 1.0
    assert moved.any() and np.abs(combined - jaw)[moved].max() > 1.0
    # The order of the shapes does not matter, and the neutral adds nothing.
    np.testing.assert_allclose(
        combined_target_mm(ict_dir / "mouthClose.obj", [ict_dir / "jawOpen.obj"]),
        combined,
        atol=1e-9,
    )
    np.testing.assert_allclose(
        combined_target_mm(
            ict_dir / "jawOpen.obj", [ict_dir / "generic_neutral_mesh.obj"]
        ),
        jaw,
        atol=1e-9,
    )
    alone = tmp_path / "mouthClose.obj"
    alone.write_text((ict_dir / "mouthClose.obj").read_text())
    with pytest.raises(IctError, match="no generic_neutral_mesh.obj beside it"):
        combined_target_mm(ict_dir / "jawOpen.obj", [alone])
    # A weight scales the whole combination's displacement from the neutral.
    third = combined_target_mm(
        ict_dir / "jawOpen.obj", [ict_dir / "mouthClose.obj"], 0.3
    )
    np.testing.assert_allclose(third, neutral + 0.3 * (combined - neutral), atol=1e-9)
    assert np.abs(third - combined)[moved].max() > 1.0
    with pytest.raises(IctError, match="no generic_neutral_mesh.obj beside it"):
        combined_target_mm(alone, weight=0.5)
    np.testing.assert_array_equal(combined_target_mm(alone, weight=1.0), close)
    for weight in (0.0, -0.3, 1.5, float("nan")):
        with pytest.raises(IctError, match=r"weight must lie in \(0, 1\]"):
            combined_target_mm(ict_dir / "jawOpen.obj", weight=weight)


def test_bad_inputs_are_clear_errors(
    imported: Path, ict_dir: Path, tmp_path: Path
) -> None:
    with pytest.raises(IctError, match="not named ict_"):
        marker_vertex_ids(["m001"])
    small = tmp_path / "small.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(IctError, match="3 vertices"):
        fit_shape(imported, small)
    with pytest.raises(IctError, match="no generic_neutral_mesh.obj"):
        import_ict(tmp_path, tmp_path / "out")
    with pytest.raises(PhysemeError):
        fit_shape(imported, tmp_path / "missing.obj")
    with pytest.raises(IctError, match="no ICT muscle 'buccinator'"):
        ict_muscles(lambda x, y, d: (x, y, d), ["buccinator"])
    with pytest.raises(IctError, match="no sliding zone 'lips' \\(known: lip_backs, "):
        build_ict_face(ict_dir, tmp_path / "spec", IctOptions(sliding=("lips",)))
    assert not (tmp_path / "spec").exists()
    refused = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "fit-shape",
            str(imported),
            str(ict_dir / "jawOpen.obj"),
        ]
        + ["--weight", "1.5", "--png", str(tmp_path / "no.png")],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert refused.returncode == 2 and "--weight" in refused.stderr, refused.stderr
    assert not (tmp_path / "no.png").exists()
    # One --png cannot hold several pictures, nor --png-dir two of one name.
    other = tmp_path / "other" / "jawOpen.obj"
    for extra, says in (
        (["--png", str(tmp_path / "no.png")], "--png-dir"),
        ([str(other)], "two targets named jawOpen"),
    ):
        refused = subprocess.run(
            [str(PHYSEME), "model", "fit-shape", str(imported)]
            + [str(ict_dir / "jawOpen.obj"), str(ict_dir / "mouthPucker.obj"), *extra],
            capture_output=True,
            text=True,
            check=False,
            timeout=120,
        )
        # The message in one line, out of the box the CLI draws around it.
        message = " ".join(refused.stderr.replace("│", " ").split())
        assert refused.returncode == 2 and says in message, refused.stderr
    assert not (tmp_path / "no.png").exists()
    # For people: a line on stderr as each shape is done, then the table and the
    # failures on stdout; a file name with brackets (markup to the terminal) intact.
    odd = tmp_path / "[odd].obj"
    odd.write_text(small.read_text())
    neutral = ict_dir / "generic_neutral_mesh.obj"
    shown = subprocess.run(
        [str(PHYSEME), "model", "fit-shape", str(imported), str(neutral), str(odd)]
        + ["--png-dir", str(tmp_path / "table")],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert shown.returncode == 1, shown.stderr
    assert "generic_neutral_mesh: explained —" in shown.stderr
    assert "[odd]: failed" in shown.stderr and "3 vertices" in shown.stderr
    rows = [line.split() for line in shown.stdout.splitlines()]
    assert ["generic_neutral_mesh", "—"] in [row[:2] for row in rows], shown.stdout
    assert "—: the shape moves no marker" in shown.stdout
    assert f"failed {odd}: {odd}: 3 vertices" in shown.stdout
    assert (tmp_path / "table" / "generic_neutral_mesh-fit.png").is_file()


def test_a_fit_must_end_at_its_target(imported: Path, ict_dir: Path) -> None:
    with pytest.raises(PhysemeError, match="end at 1.0"):
        fit_shape(imported, ict_dir / "jawOpen.obj", stages=(0.5,))
