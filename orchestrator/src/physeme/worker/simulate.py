"""Forward simulation of a synthesized signal: activations + jaw → skin and markers per frame.

One ``Forward`` request to a worker with the model loaded; every frame is warm-started
from the previous one (the worker does that), so a sequence costs about one Newton
solve per frame. The reply's skin positions come in the order of
``ForwardDone.skin_nodes``; :class:`SimulatedSequence` re-indexes them to every node of
the skin triangles so a frame is a mesh.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle
from physeme.v1 import worker_pb2 as pb
from physeme.worker.forward import build_forward_request, run_forward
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
    """A quasistatic ``Forward`` request without contact for a signal (the tolerances of
    :data:`FORWARD_RELATIVE_TOLERANCE`); other modes: :func:`build_forward_request`.

    Args:
        activations: (F, muscles), each in its muscle's range, the model's muscle order.
        jaw: (F, 3) opening (rad), left and right condyle slide (m) — the worker's units.
    """
    return with_tolerances(build_forward_request(activations, jaw))


def with_tolerances(request: pb.Forward) -> pb.Forward:
    """``request`` with :data:`FORWARD_RELATIVE_TOLERANCE` unless it sets its own."""
    if request.newton.relative_tolerance == 0:
        request.newton.relative_tolerance = FORWARD_RELATIVE_TOLERANCE
    if request.newton.absolute_tolerance == 0:
        request.newton.absolute_tolerance = FORWARD_ABSOLUTE_TOLERANCE_N
    return request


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
        activations: (F, muscles), each in its muscle's range.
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
    result = run_forward(worker, message, on_frame=on_frame)
    if len(result.status) != frames:
        raise PhysemeError(f"the worker answered {len(result.status)} of {frames} frames")
    # Reorder the reply's skin rows into the mesh's vertex order.
    order = np.argsort(result.skin_nodes)
    rows = order[np.searchsorted(result.skin_nodes[order], skin.node_ids)]
    if not np.array_equal(result.skin_nodes[rows], skin.node_ids):
        raise PhysemeError("the worker's skin nodes do not cover the model's skin triangles")
    skin_mm = result.skin_m[:, rows] * 1e3
    markers = result.markers_m * 1e3
    converged = np.array([status == "converged" for status in result.status])
    iterations = result.iterations
    seconds = result.total_seconds
    return SimulatedSequence(skin, skin_mm, markers, converged, iterations, seconds)
