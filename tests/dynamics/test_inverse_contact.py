"""Contact in the inverse: lips pressed together, solved from their markers.

The markers come from the forward simulation of the pressed-lips gesture WITH
lip-lip contact (test_face_dynamics.py's press). Inverting them with contact
in the equilibrium reproduces them and keeps the lips out of each other; the
flesh alone (the inverse's default) cannot reach the contact-shaped lips.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from physeme.jobs.tasks import ShardTask
from physeme.model.bundle import ModelBundle
from physeme.v1 import worker_pb2 as pb
from physeme.worker.forward import Contact, build_forward_request, run_forward
from physeme.worker.process import WorkerProcess

from .test_face_dynamics import _depth_inside_flesh, _lip_press, _lip_vertices

FloatArray = npt.NDArray[np.float64]


def _invert(
    worker: WorkerProcess, face: ModelBundle, markers: FloatArray, contact: bool
) -> tuple[list[pb.InverseFrame], FloatArray]:
    """Every frame's reply and the final equilibrium positions (#nodes × 3)."""
    settings: dict[str, object] = {"contact": {"self_contact": True}} if contact else {}
    task = ShardTask(
        job_id=0,
        shard_id=0,
        take_id=0,
        attempt=1,
        holder="test",
        model_path=str(face.path),
        first_frame=0,
        commit_start=0,
        end=len(markers),
        markers_m=markers,
        settings=settings,
    )
    frames: list[pb.InverseFrame] = []
    done: pb.ShardDone | None = None
    for reply in worker.stream(
        task.request(),
        is_last=lambda r: r.HasField("shard_done"),
        timeout_per_reply=600,
    ):
        if reply.HasField("shard_done"):
            done = reply.shard_done
        else:
            frames.append(reply.inverse_frame)
    assert done is not None
    x = np.frombuffer(done.final_state.positions, dtype="<f8").reshape(-1, 3)
    return frames, x


def test_inverting_pressed_lips_with_contact_keeps_them_apart(
    face_worker: WorkerProcess, small_face: ModelBundle
) -> None:
    a, jaw = _lip_press(small_face)
    frames = len(a)
    truth = run_forward(
        face_worker,
        build_forward_request(a, jaw, contact=Contact(teeth=False), include_nodes=True),
    )
    assert truth.failed_frames == 0 and truth.nodes_m is not None
    lips = _lip_vertices(small_face)
    assert _depth_inside_flesh(small_face, truth.nodes_m[-1], lips) < 2e-4

    with_contact, x_contact = _invert(
        face_worker, small_face, truth.markers_m, contact=True
    )
    without, x_flesh = _invert(face_worker, small_face, truth.markers_m, contact=False)
    assert [f.status for f in with_contact] == ["converged"] * frames
    rms_contact = with_contact[-1].marker_rms_mm
    rms_flesh = without[-1].marker_rms_mm
    depth_contact = _depth_inside_flesh(small_face, x_contact, lips)
    depth_flesh = _depth_inside_flesh(small_face, x_flesh, lips)
    print(
        f"last frame: marker RMS {rms_contact:.3f} mm with contact, {rms_flesh:.3f} mm without; "
        f"lips {depth_contact * 1e3:.3f} mm / {depth_flesh * 1e3:.3f} mm inside flesh"
    )
    # Noise-free markers of the same model: the contact inverse reproduces them.
    assert rms_contact < 0.2, rms_contact
    # Tolerance 0.2 mm, as for the forward press (the penalty leaves ~0.1 mm).
    assert depth_contact < 2e-4, depth_contact
    # The flesh alone fits the same markers worse, with the lips inside each other.
    assert rms_contact < rms_flesh
    assert depth_flesh > 3e-4, depth_flesh
