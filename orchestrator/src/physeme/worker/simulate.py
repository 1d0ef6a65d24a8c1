"""Forward simulation of a synthesized signal: activations + jaw → skin and markers per frame.

One ``Forward`` request to a worker with the model loaded; every frame is warm-started
from the previous one (the worker does that), so a sequence costs about one Newton
solve per frame. The reply's skin positions come in the order of
``ForwardDone.skin_nodes``; :class:`SimulatedSequence` re-indexes them to every node of
the skin triangles so a frame is a mesh.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle
from physeme.v1 import worker_pb2 as pb
from physeme.worker.process import WorkerProcess

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclasses.dataclass(frozen=True)
class SkinMesh:
    """The skin as its own triangle mesh: compact vertex numbering of the model's skin.

    Attributes:
        node_ids: (V,) model node index of each skin vertex, sorted.
        triangles: (S, 3) indices into ``node_ids`` (outward).
        rest_mm: (V, 3) rest positions, mm, model frame.
    """

    node_ids: IntArray
    triangles: IntArray
    rest_mm: FloatArray

    @staticmethod
    def of(model: ModelBundle) -> SkinMesh:
        """The skin of a model bundle."""
        node_ids = np.unique(model.skin_triangles).astype(np.int64)
        triangles = np.searchsorted(node_ids, model.skin_triangles).astype(np.int64)
        return SkinMesh(node_ids, triangles, model.nodes_m[node_ids] * 1e3)


@dataclasses.dataclass(frozen=True)
class SimulatedSequence:
    """Skin and markers of every frame of a forward simulation (model frame, mm).

    Attributes:
        skin: The mesh the positions belong to.
        skin_mm: (F, V, 3) skin vertex positions.
        markers_mm: (F, M, 3) marker positions (the model's markers).
        converged: (F,) whether each frame's Newton solve converged.
        newton_iterations: (F,) Newton iterations per frame.
        seconds: Wall time of the whole request.
    """

    skin: SkinMesh
    skin_mm: FloatArray
    markers_mm: FloatArray
    converged: npt.NDArray[np.bool_]
    newton_iterations: npt.NDArray[np.int64]
    seconds: float

    @property
    def frame_count(self) -> int:
        """Frames simulated."""
        return int(self.skin_mm.shape[0])


#: Newton tolerances of :func:`forward_request`: the residual falls by 10⁶ per frame
#: (or below 1e-8 N). Measured on the generated face (26.6k tets, a 120 Hz take), the
#: markers agree with those of the worker's default 10⁸ to within 1 nm, for 16 % fewer
#: Newton iterations.
FORWARD_RELATIVE_TOLERANCE = 1e-6
FORWARD_ABSOLUTE_TOLERANCE_N = 1e-8


def forward_request(activations: FloatArray, jaw: FloatArray) -> pb.Forward:
    """A ``Forward`` request for a signal (tolerances: see :data:`FORWARD_RELATIVE_TOLERANCE`).

    Args:
        activations: (F, muscles) in [0, 1], the model's muscle order.
        jaw: (F, 3) opening (rad), left and right condyle slide (m) — the worker's units.
    """
    if activations.ndim != 2 or jaw.shape != (len(activations), 3):
        raise PhysemeError(
            f"signal shapes disagree: activations {activations.shape}, jaw {jaw.shape}"
        )
    if not (np.isfinite(activations).all() and np.isfinite(jaw).all()):
        raise PhysemeError("the signal has NaN or infinite values")
    return pb.Forward(
        frames=[
            pb.ForwardInput(activations=a.tolist(), jaw=j.tolist())
            for a, j in zip(np.asarray(activations, float), np.asarray(jaw, float), strict=True)
        ],
        newton=pb.NewtonSettings(
            relative_tolerance=FORWARD_RELATIVE_TOLERANCE,
            absolute_tolerance=FORWARD_ABSOLUTE_TOLERANCE_N,
        ),
    )


def simulate(
    worker: WorkerProcess,
    model: ModelBundle,
    activations: FloatArray,
    jaw: FloatArray,
    on_frame: Callable[[int], None] | None = None,
    request: pb.Forward | None = None,
) -> SimulatedSequence:
    """Simulates a signal on a worker that has ``model`` loaded.

    Args:
        activations: (F, muscles) in [0, 1].
        jaw: (F, 3) rad, m, m.
        on_frame: Called with each frame number as its reply arrives (progress).
        request: A prepared request to send instead (its frames must match the signal),
            e.g. one with dynamics or contact settings.

    Raises:
        PhysemeError: The signal does not fit the model, or the worker failed.
    """
    if activations.shape[1] != len(model.muscle_names):
        raise PhysemeError(
            f"signal has {activations.shape[1]} muscles; the model has {len(model.muscle_names)}"
        )
    message = request if request is not None else forward_request(activations, jaw)
    frames = len(message.frames)
    if frames != len(activations):
        raise PhysemeError(f"request has {frames} frames, the signal {len(activations)}")
    skin = SkinMesh.of(model)
    raw_skin: list[bytes] = [b""] * frames
    markers = np.full((frames, len(model.marker_names), 3), np.nan)
    converged = np.zeros(frames, dtype=bool)
    iterations = np.zeros(frames, dtype=np.int64)
    started = time.perf_counter()
    skin_nodes: IntArray | None = None
    for reply in worker.stream(message, is_last=lambda r: r.HasField("forward_done")):
        if reply.HasField("forward_done"):
            skin_nodes = np.asarray(reply.forward_done.skin_nodes, dtype=np.int64)
            break
        frame = reply.forward_frame
        raw_skin[frame.frame] = frame.skin_positions
        markers[frame.frame] = np.frombuffer(frame.marker_positions, "<f8").reshape(-1, 3) * 1e3
        converged[frame.frame] = frame.summary.status == "converged"
        iterations[frame.frame] = frame.summary.iterations
        if on_frame is not None:
            on_frame(frame.frame)
    seconds = time.perf_counter() - started
    if skin_nodes is None or any(len(r) == 0 for r in raw_skin):
        raise PhysemeError("the worker's forward reply is incomplete")
    # Reorder the reply's skin rows into the mesh's vertex order.
    rows = np.searchsorted(skin_nodes, skin.node_ids) if np.all(np.diff(skin_nodes) > 0) else None
    if rows is None:
        order = np.argsort(skin_nodes)
        rows = order[np.searchsorted(skin_nodes[order], skin.node_ids)]
    if not np.array_equal(skin_nodes[rows], skin.node_ids):
        raise PhysemeError("the worker's skin nodes do not cover the model's skin triangles")
    skin_mm = np.stack(
        [np.frombuffer(r, "<f4").reshape(-1, 3)[rows].astype(np.float64) * 1e3 for r in raw_skin]
    )
    return SimulatedSequence(skin, skin_mm, markers, converged, iterations, seconds)
