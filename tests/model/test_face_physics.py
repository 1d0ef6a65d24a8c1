"""Physics sanity of the generated face, through the worker's Forward request.

Activating a muscle must move the face the way the muscle moves a real face:
the zygomaticus major pulls the mouth corner up and back, the orbicularis
oris narrows the mouth, opening the jaw opens the lips, and a symmetric
activation gives a symmetric face.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess, WorkerRequestError

Array = npt.NDArray[np.float64]


@pytest.fixture(scope="module")
def bundle(generated_face_bundle: Path) -> ModelBundle:
    return read_bundle(generated_face_bundle)


@pytest.fixture(scope="module")
def worker(bundle: ModelBundle) -> Iterator[WorkerProcess]:
    with WorkerProcess(WorkerSettings(request_timeout_s=300)) as process:
        process.request(pb.LoadModel(path=str(bundle.path)))
        yield process


def simulate(worker: WorkerProcess, bundle: ModelBundle, jaw: tuple[float, float, float] = (0, 0, 0),
             **activations: float) -> Array:
    """Marker positions (M × 3, mm) at equilibrium for the given activations."""
    a = np.zeros(len(bundle.muscle_names))
    for name, value in activations.items():
        a[bundle.muscle_names.index(name)] = value
    replies = list(
        worker.stream(
            pb.Forward(frames=[pb.ForwardInput(activations=list(a), jaw=list(jaw))]),
            is_last=lambda r: r.HasField("forward_done"),
            timeout_per_reply=300,
        )
    )
    frame = replies[0].forward_frame
    assert frame.summary.status == "converged", frame.summary
    assert replies[-1].forward_done.frames == 1
    return np.frombuffer(frame.marker_positions, dtype=np.float64).reshape(-1, 3) * 1e3


def nearest_marker(bundle: ModelBundle, point_mm: tuple[float, float]) -> int:
    rest = bundle.marker_positions_m() * 1e3
    return int(np.argmin(np.hypot(rest[:, 0] - point_mm[0], rest[:, 1] - point_mm[1])))


def test_zygomaticus_major_pulls_the_mouth_corner_up_and_back(
    worker: WorkerProcess, bundle: ModelBundle
) -> None:
    rest = bundle.marker_positions_m() * 1e3
    smile = simulate(worker, bundle, zygomaticus_major_l=0.2, zygomaticus_major_r=0.2)
    corner = nearest_marker(bundle, (28.0, 0.0))  # just outside the left cheilion
    moved = smile[corner] - rest[corner]
    assert moved[1] > 0.5, moved  # up (mm)
    assert moved[0] > 0.0 or moved[2] < 0.0, moved  # out toward the cheekbone and/or back
    assert np.linalg.norm(moved) > 1.0


def test_orbicularis_oris_narrows_the_mouth(worker: WorkerProcess, bundle: ModelBundle) -> None:
    rest = bundle.marker_positions_m() * 1e3
    oris = {name: 0.2 for name in bundle.muscle_names if name.startswith("orbicularis_oris")}
    pursed = simulate(worker, bundle, **oris)
    left, right = nearest_marker(bundle, (28.0, 0.0)), nearest_marker(bundle, (-28.0, 0.0))
    width_rest = abs(rest[left, 0] - rest[right, 0])
    width_pursed = abs(pursed[left, 0] - pursed[right, 0])
    assert width_pursed < width_rest - 0.5, (width_rest, width_pursed)


def test_opening_the_jaw_opens_the_lips(worker: WorkerProcess, bundle: ModelBundle) -> None:
    rest = bundle.marker_positions_m() * 1e3
    opened = simulate(worker, bundle, jaw=(0.12, 0.0, 0.0))
    upper, lower = nearest_marker(bundle, (0.0, 5.0)), nearest_marker(bundle, (0.0, -6.0))
    gap_rest = rest[upper, 1] - rest[lower, 1]
    gap_open = opened[upper, 1] - opened[lower, 1]
    assert gap_open > gap_rest + 3.0, (gap_rest, gap_open)
    chin = nearest_marker(bundle, (0.0, -45.0))
    assert opened[chin, 1] < rest[chin, 1] - 5.0  # the chin goes down with the mandible


def test_symmetric_activation_gives_a_symmetric_face(
    worker: WorkerProcess, bundle: ModelBundle
) -> None:
    a = np.zeros(len(bundle.muscle_names))
    for name in ("zygomaticus_major_l", "zygomaticus_major_r"):
        a[bundle.muscle_names.index(name)] = 0.15
    replies = list(
        worker.stream(
            pb.Forward(frames=[pb.ForwardInput(activations=list(a), jaw=[0, 0, 0])]),
            is_last=lambda r: r.HasField("forward_done"),
            timeout_per_reply=300,
        )
    )
    nodes = np.array(replies[-1].forward_done.skin_nodes)
    skin = np.frombuffer(replies[0].forward_frame.skin_positions, dtype=np.float32)
    rest = bundle.nodes_m[nodes] * 1e3
    moved = skin.reshape(-1, 3).astype(np.float64) * 1e3 - rest
    # Compare the displacement field with its mirror image over the lower face,
    # interpolating the right side at each left node's mirrored position
    # (inverse-distance over the 4 nearest right-side nodes: the tet mesh is
    # not mirror-exact).
    region = (rest[:, 1] > -35) & (rest[:, 1] < 30) & (rest[:, 2] > 60)
    left = np.where(region & (rest[:, 0] > 3))[0]
    right = np.where(region & (rest[:, 0] < -3))[0]
    mirrored_positions = rest[left] * np.array([-1.0, 1.0, 1.0])
    distances = np.linalg.norm(mirrored_positions[:, None] - rest[right][None], axis=2)
    nearest = np.argsort(distances, axis=1)[:, :4]
    weights = 1.0 / (np.take_along_axis(distances, nearest, axis=1) + 0.2)
    weights /= weights.sum(axis=1, keepdims=True)
    right_at_mirror = np.einsum("nk,nkc->nc", weights, moved[right][nearest])
    mirrored = right_at_mirror * np.array([-1.0, 1.0, 1.0])
    difference = np.linalg.norm(moved[left] - mirrored) / np.linalg.norm(moved[left])
    assert difference < 0.15, difference
    assert np.abs(moved[left]).max() > 1.0  # the smile did move the face


def test_forward_rejects_bad_requests(worker: WorkerProcess, bundle: ModelBundle) -> None:
    with pytest.raises(WorkerRequestError, match="activations"):
        worker.request(pb.Forward(frames=[pb.ForwardInput(activations=[0.1], jaw=[0, 0, 0])]))
    with pytest.raises(WorkerRequestError, match=r"not in \[0, 1\]"):
        worker.request(pb.Forward(frames=[pb.ForwardInput(
            activations=[2.0] * len(bundle.muscle_names), jaw=[0, 0, 0])]))
    assert worker.request(pb.Ping(nonce=1)).pong.nonce == 1  # still serving


def test_forward_needs_a_model() -> None:
    with WorkerProcess() as fresh, pytest.raises(WorkerRequestError) as err:
        fresh.request(pb.Forward(frames=[]))
    assert err.value.code == "FAILED_PRECONDITION"
