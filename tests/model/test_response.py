"""The linear ceiling of a model (`physeme model response`): each actuator's response at
rest, and the bounded least squares of a target against them, on the ICT face."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from physeme.errors import PhysemeError
from physeme.model.bundle import read_bundle
from physeme.model.fit import combined_target_mm, target_markers_mm
from physeme.model.ict import IctOptions, import_ict
from physeme.model.response import (
    JAW_PARAMETERS,
    Responses,
    actuator_responses,
    explained,
    model_ranges,
)
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from physeme.worker.forward import build_forward_request, run_forward

PHYSEME = Path(sys.executable).parent / "physeme"


@pytest.fixture(scope="module")
def bundle(ict_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    # The coarsest ICT face (~17k tets), one drive per muscle: 53 actuators.
    root = tmp_path_factory.mktemp("ict-response")
    options = IctOptions(fascicles=False)
    import_ict(ict_dir, root / "bundle", target_tets=3000, options=options)
    return root / "bundle"


@pytest.fixture(scope="module")
def responses(bundle: Path) -> Responses:
    seen: list[tuple[int, int]] = []
    result = actuator_responses(
        bundle, on_column=lambda done, total: seen.append((done, total))
    )
    assert seen[-1] == (len(result.names), len(result.names))
    return result


def _forward_markers_mm(
    bundle: Path, activations: np.ndarray, jaw: np.ndarray
) -> np.ndarray:
    with WorkerProcess() as worker:
        worker.request(pb.LoadModel(path=str(bundle)))
        result = run_forward(
            worker, build_forward_request(activations[None], jaw[None])
        )
    assert result.failed_frames == 0
    return result.markers_m[0] * 1e3


def test_responses_are_each_actuator_alone(bundle: Path, responses: Responses) -> None:
    model = read_bundle(bundle)
    assert responses.names == (*model.muscle_names, *(n for n, _ in JAW_PARAMETERS))
    markers = len(model.marker_names)
    assert responses.columns_mm.shape == (3 * markers, len(responses.names))
    assert (
        np.abs(responses.columns_mm).max(axis=0) > 0
    ).all()  # each one moves the face
    # The jaw's opening drops the chin: the lowest markers move down, per radian.
    opening = responses.columns_mm[:, responses.names.index("jaw_opening")].reshape(
        -1, 3
    )
    chin = responses.neutral_mm[:, 1] < np.percentile(responses.neutral_mm[:, 1], 5)
    assert (opening[chin, 1] < -20.0).all()  # mm per radian: > 1.7 mm at 5°
    # A muscle's column is its forward solve at the amplitude, over the amplitude.
    k = responses.names.index("zygomaticus_major_l")
    a = np.zeros(len(model.muscle_names))
    a[k] = responses.amplitude
    moved = _forward_markers_mm(bundle, a, np.zeros(3)) - responses.neutral_mm
    np.testing.assert_allclose(
        responses.columns_mm[:, k], moved.ravel() / responses.amplitude, atol=1e-6
    )
    lower, upper = model_ranges(model)
    np.testing.assert_array_equal(responses.lower, lower)
    np.testing.assert_array_equal(responses.upper, upper)
    np.testing.assert_allclose(lower[: len(model.muscle_names)], model.activation_lower)
    assert upper[-3] == pytest.approx(math.radians(model.proto.jaw.opening_max_deg))


def test_a_shape_the_model_made_lies_in_its_span(
    bundle: Path, responses: Responses
) -> None:
    """Two muscles (one on each side) at the responses' amplitude and the jaw opened by
    its step superpose nearly linearly: explained near 1 and the parameters found
    again. A muscle relaxed below its tone is found relaxed; the responses are secants,
    so that is only roughly linear (a relaxed fibre's push is not a pull reversed)."""
    model = read_bundle(bundle)
    a = np.zeros(len(model.muscle_names))
    zygomaticus = model.muscle_names.index("zygomaticus_major_l")
    depressor = model.muscle_names.index("depressor_anguli_oris_r")
    a[zygomaticus] = a[depressor] = responses.amplitude
    jaw = np.array([JAW_PARAMETERS[0][1], 0.0, 0.0])
    share, parameters = explained(responses, _forward_markers_mm(bundle, a, jaw))
    assert share > 0.95, share
    assert parameters[zygomaticus] == pytest.approx(a[zygomaticus], abs=0.05)
    assert parameters[depressor] == pytest.approx(a[depressor], abs=0.05)
    assert parameters[len(a)] == pytest.approx(jaw[0], rel=0.05)
    assert (parameters >= responses.lower - 1e-9).all()
    assert (parameters <= responses.upper + 1e-9).all()

    relaxed = np.zeros(len(model.muscle_names))
    relaxed[depressor] = 0.5 * model.activation_lower[depressor]
    share, parameters = explained(
        responses, _forward_markers_mm(bundle, relaxed, np.zeros(3))
    )
    assert share > 0.6, share
    assert parameters[depressor] < 0.5 * relaxed[depressor]
    assert parameters[depressor] >= model.activation_lower[depressor] - 1e-9


def test_a_real_shape_has_a_ceiling_below_one(
    bundle: Path, responses: Responses, ict_dir: Path
) -> None:
    model = read_bundle(bundle)
    path = ict_dir / "jawOpen.obj"
    target = target_markers_mm(model, combined_target_mm(path), path)
    in_range, parameters = explained(responses, target)
    whole, _ = explained(responses, target, whole_range=True)
    assert 0.7 < in_range < 1.0
    assert in_range <= whole + 1e-9 < 1.0  # more freedom can only explain more
    assert math.degrees(parameters[len(model.muscle_names)]) > 10.0  # the jaw opens


def test_bad_inputs_are_clear_errors(
    bundle: Path, responses: Responses, ict_dir: Path, tmp_path: Path
) -> None:
    with pytest.raises(PhysemeError, match="amplitude must lie in"):
        actuator_responses(bundle, amplitude=0.0)
    with pytest.raises(PhysemeError, match="marker coordinates"):
        explained(responses, responses.neutral_mm[:-1])
    with pytest.raises(PhysemeError, match="does not move"):
        explained(responses, responses.neutral_mm.copy())
    # The command reads every target before it solves anything.
    small = tmp_path / "small.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    result = subprocess.run(
        [
            str(PHYSEME),
            "model",
            "response",
            str(bundle),
            str(ict_dir / "jawOpen.obj"),
            str(small),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert result.returncode != 0
    assert "3 vertices" in result.stderr + result.stdout
