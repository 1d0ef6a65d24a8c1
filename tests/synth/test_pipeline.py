"""Synthesis end to end on the tiny real model: every step real, outputs checked."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.align import Phone
from physeme.errors import PhysemeError
from physeme.model.bundle import read_bundle
from physeme.physemes import Physeme
from physeme.synth.basis import ShapeBasis, compute_basis
from physeme.synth.outputs import read_displacement_map, read_obj_vertices
from physeme.synth.pipeline import SynthOptions, SynthResult, synthesize, to_world
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from physeme.worker.simulate import simulate

_spec = importlib.util.spec_from_file_location(
    "synth_helpers", Path(__file__).with_name("helpers.py")
)
assert _spec is not None and _spec.loader is not None
helpers = sys.modules.get("synth_helpers") or importlib.util.module_from_spec(_spec)
if "synth_helpers" not in sys.modules:
    sys.modules["synth_helpers"] = helpers
    _spec.loader.exec_module(helpers)
TARGET = helpers.TARGET


@pytest.fixture(scope="module")
def synthesized(
    tiny_model: Any,
    library: dict[Phone, list[Physeme]],
    tmp_path_factory: pytest.TempPathFactory,
) -> SynthResult:
    model = read_bundle(tiny_model.path)
    out = tmp_path_factory.mktemp("synth")
    with WorkerProcess() as worker:
        return synthesize(
            TARGET, library, model, worker, out, SynthOptions(seed=3, exr_size=64)
        )


def test_every_output_is_written_and_consistent(synthesized: SynthResult) -> None:
    out = synthesized.out
    frames = len(synthesized.times_s)
    assert synthesized.simulated is not None
    assert synthesized.simulated.converged.all()
    report = json.loads((out / "report.json").read_text())
    assert report["frames"] == frames
    assert [s["phone"] for s in report["slots"]] == ["pau", "p", "aa", "m", "pau"]
    assert report["slots"][2]["take"] == "take_mop"  # the only aa
    objs = sorted((out / "obj").glob("frame_*.obj"))
    assert len(objs) == frames
    world = to_world(synthesized.skin_mm, synthesized.head_poses)
    middle = frames // 2
    np.testing.assert_allclose(
        read_obj_vertices(objs[middle]), world[middle], atol=1e-3
    )
    exrs = sorted((out / "exr").glob("disp_*.exr"))
    assert len(exrs) == frames
    for name in ("activations.png", "contact_sheet.png", "sequence.usda", "signal.npz"):
        assert (out / name).stat().st_size > 1000, name


def test_usd_holds_the_animation(synthesized: SynthResult) -> None:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(synthesized.out / "sequence.usda"))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin"))
    points = mesh.GetPointsAttr()
    frames = len(synthesized.times_s)
    assert points.GetNumTimeSamples() == frames
    assert stage.GetTimeCodesPerSecond() == pytest.approx(synthesized.blended.rate_hz)
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.001)
    world = to_world(synthesized.skin_mm, synthesized.head_poses)
    last = np.array(points.Get(Usd.TimeCode(frames - 1)))
    np.testing.assert_allclose(last, world[-1], atol=1e-3)
    assert len(mesh.GetFaceVertexCountsAttr().Get()) == len(
        synthesized.simulated.skin.triangles
    )


def test_displacement_maps_show_the_skin_displacement(synthesized: SynthResult) -> None:
    sim = synthesized.simulated
    assert sim is not None
    displacement = sim.skin_mm - sim.skin.rest_mm
    frame = int(np.argmax(np.abs(displacement).max(axis=(1, 2))))
    rgb, alpha = read_displacement_map(
        synthesized.out / "exr" / f"disp_{frame:04d}.exr"
    )
    assert 0.3 < alpha.mean() <= 1.0
    covered = rgb[alpha > 0]
    # Every texel is a convex combination of vertex displacements: inside their range.
    lo, hi = displacement[frame].min(axis=0), displacement[frame].max(axis=0)
    assert (covered >= lo - 1e-4).all() and (covered <= hi + 1e-4).all()
    assert np.abs(covered).max() > 0.5 * np.abs(displacement[frame]).max()


def test_same_seed_same_arrangement(
    tiny_model: Any,
    library: dict[Phone, list[Physeme]],
    synthesized: SynthResult,
    tmp_path: Path,
) -> None:
    model = read_bundle(tiny_model.path)
    options = SynthOptions(seed=3, simulate=False, exr_size=0, write_obj=False, write_usd=False,
                           contact_frames=0, basis_cache=synthesized.out / f"basis-{model.sha256[:16]}.npz")  # fmt: skip
    with WorkerProcess() as worker:
        again = synthesize(TARGET, library, model, worker, tmp_path, options)
    assert again.selection.choice == synthesized.selection.choice
    np.testing.assert_array_equal(again.activations, synthesized.activations)
    assert again.simulated is None


def test_preview_is_close_to_the_simulation(synthesized: SynthResult) -> None:
    sim = synthesized.simulated
    assert sim is not None
    motion = np.linalg.norm(sim.markers_mm - sim.markers_mm[0], axis=2).max()
    error = np.linalg.norm(
        synthesized.preview_markers_mm - sim.markers_mm, axis=2
    ).max()
    assert motion > 0.5  # the face moved
    assert error < 0.35 * motion, (error, motion)


def test_basis_is_the_secant_of_the_forward_map(tiny_model: Any) -> None:
    """∂x/∂c from the basis against a direct forward solve at half the step."""
    model = read_bundle(tiny_model.path)
    with WorkerProcess() as worker:
        worker.request(pb.LoadModel(path=str(model.path)))
        basis: ShapeBasis = compute_basis(worker, model, activation_step=0.2)
        a = np.array([[0.0, 0.0], [0.1, 0.0]])
        run = simulate(worker, model, a, np.zeros((2, 3)))
    predicted = basis.marker_rest_mm + 0.1 * basis.marker_response_mm[0]
    moved = np.linalg.norm(run.markers_mm[1] - run.markers_mm[0], axis=1).max()
    assert moved > 0.1
    np.testing.assert_allclose(run.markers_mm[0], basis.marker_rest_mm, atol=1e-6)
    assert np.abs(run.markers_mm[1] - predicted).max() < 0.15 * moved
    weights = basis.selection_weights()
    assert weights.shape == (2 + 3,) and (weights > 0).all()


def test_a_phone_without_physemes_is_a_clear_error(
    tiny_model: Any, library: dict[Phone, list[Physeme]], tmp_path: Path
) -> None:
    model = read_bundle(tiny_model.path)
    target = helpers.timeline(("pau", 0.1), ("s", 0.1), ("aa", 0.1), ("pau", 0.1))
    with (
        WorkerProcess() as worker,
        pytest.raises(PhysemeError, match="no physeme for s"),
    ):
        synthesize(target, library, model, worker, tmp_path)
