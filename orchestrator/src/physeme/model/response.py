"""How much of a shape a model's actuators can explain at all: ``physeme model response``.

A fit (:mod:`physeme.model.fit`) is a nonlinear solve of minutes. Its ceiling is close
to that of the model linearised at rest: each actuator alone (a muscle, a pressure, at
``amplitude``; the jaw's opening and each condyle's slide by a small step) moves the
markers by a response, and the bounded linear least squares of a target's displacement
against those responses (:func:`explained`, the model's activation and jaw ranges)
says how much of it their span holds. On the ICT face the fits with one drive per muscle
had reached that ceiling (the six unseen shapes' mean 0.675 fitted, 0.688 linear), and
the changes that did not raise the ceiling did not raise the fits either; driving the
fans by fascicle raised both. So a change to the model is judged here first, in a few
minutes, before the fits of an hour: what matters is how much it raises the ceiling.

The responses are secants (the forward solve at ``amplitude`` from rest, over the
amplitude), so saturation and the large-strain stiffening of the flesh are not in them:
the ceiling is an estimate, above a fit where the target needs an actuator far beyond
its amplitude (ICT's mouthClose alone: 0.64 linear, 0.43 fitted). Nor do the actuators
superpose: the ceiling's own parameters, simulated, explain much less than it says
(five fascicles per fan, 27k tets: mouthPress_L 0.33 against 0.69 linear, mouthSmile_L
0.63 against 0.84, mouthClose 0.41 against 0.69; its 55 muscles above 0.2 for
mouthClose move the markers by 2.8 mm RMS together against 4.0 mm for the sum of each
alone), while the fits find other activations that explain as much (mouthPress_L
0.70). So it ranks changes to the model; it is not a starting point for a fit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.model.fit import FORWARD_MAX_NEWTON_ITERATIONS
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from physeme.worker.forward import build_forward_request, run_forward

FloatArray = npt.NDArray[np.float64]

#: The jaw's parameters after the actuators, with the step of each response: opening
#: (radians), left and right condyle slide (metres).
JAW_PARAMETERS: tuple[tuple[str, float], ...] = (
    ("jaw_opening", math.radians(5.0)),
    ("slide_left", 1e-3),
    ("slide_right", 1e-3),
)


@dataclass(frozen=True)
class Responses:
    """Each actuator's (and jaw parameter's) marker response at rest.

    Attributes:
        names: the model's actuators in activation order, then the JAW_PARAMETERS.
        columns_mm: 3M × (A + 3): marker displacement (x, y, z per marker, in marker
            order), mm per unit of activation, per radian of opening, per metre of
            slide.
        neutral_mm: M × 3 markers at rest.
        lower, upper: the model's range of each column's parameter (activations:
            [−tone, 1 − tone]; the jaw frame's opening and slide limits).
        amplitude: the activation each actuator's response was solved at.
        seconds: wall time of the forward solves.
    """

    names: tuple[str, ...]
    columns_mm: FloatArray
    neutral_mm: FloatArray
    lower: FloatArray
    upper: FloatArray
    amplitude: float
    seconds: float


def model_ranges(model: ModelBundle) -> tuple[FloatArray, FloatArray]:
    """(lower, upper) of the activations and the jaw (radians, metres): the inverse's
    bounds."""
    jaw = model.proto.jaw
    lower = np.r_[
        model.activation_lower,
        math.radians(jaw.opening_min_deg),
        jaw.slide_min_m,
        jaw.slide_min_m,
    ]
    upper = np.r_[
        model.activation_upper,
        math.radians(jaw.opening_max_deg),
        jaw.slide_max_m,
        jaw.slide_max_m,
    ]
    return lower, upper


def actuator_responses(
    bundle: Path,
    amplitude: float = 0.5,
    worker_settings: WorkerSettings | None = None,
    on_column: Callable[[int, int], None] | None = None,
    timeout_s: float = 600.0,
) -> Responses:
    """One forward solve from rest per actuator (at ``amplitude``) and per jaw
    parameter. ``on_column(done, total)`` reports progress.

    Raises:
        PhysemeError: amplitude outside (0, 1], an unreadable model, a forward solve
            that did not converge.
    """
    if not 0.0 < amplitude <= 1.0:
        raise PhysemeError(f"the response amplitude must lie in (0, 1], not {amplitude}")
    started = time.perf_counter()
    model = read_bundle(bundle)
    actuators = len(model.muscle_names)
    names = (*model.muscle_names, *(name for name, _ in JAW_PARAMETERS))
    neutral_mm = model.marker_positions_m() * 1e3
    columns: list[FloatArray] = []
    with WorkerProcess(worker_settings) as worker:
        worker.request(pb.LoadModel(path=str(model.path)))
        for k, name in enumerate(names):
            activations = np.zeros((1, actuators))
            jaw = np.zeros((1, 3))
            step = amplitude
            if k < actuators:
                activations[0, k] = amplitude
            else:
                step = JAW_PARAMETERS[k - actuators][1]
                jaw[0, k - actuators] = step
            request = build_forward_request(activations, jaw)
            request.newton.max_iterations = FORWARD_MAX_NEWTON_ITERATIONS
            result = run_forward(worker, request, timeout_per_frame_s=timeout_s)
            if result.failed_frames:
                raise PhysemeError(f"the forward solve of {name} alone did not converge")
            columns.append((result.markers_m[0] * 1e3 - neutral_mm).ravel() / step)
            if on_column is not None:
                on_column(k + 1, len(names))
    lower, upper = model_ranges(model)
    return Responses(
        names=names,
        columns_mm=np.column_stack(columns),
        neutral_mm=neutral_mm,
        lower=lower,
        upper=upper,
        amplitude=amplitude,
        seconds=time.perf_counter() - started,
    )


def explained(
    responses: Responses, target_mm: FloatArray, whole_range: bool = False
) -> tuple[float, FloatArray]:
    """(explained, parameters): 1 − RMS(J p − d) / RMS(d) over the markers for the
    bounded least-squares p, d the target's displacement from the neutral (M × 3 mm
    targets, marker order). ``whole_range``: the activations in [−1, 1] instead of the
    model's range (the jaw keeps its limits), what more relaxation or force could reach.

    Raises:
        PhysemeError: a target of another marker count, or one that does not move.
    """
    from scipy.optimize import lsq_linear  # type: ignore[import-untyped]

    if target_mm.shape != responses.neutral_mm.shape:
        raise PhysemeError(
            f"the target has {target_mm.shape} marker coordinates, the model "
            f"{responses.neutral_mm.shape}"
        )
    displacement = (target_mm - responses.neutral_mm).ravel()
    moved = float(np.sqrt(np.mean(np.sum(displacement.reshape(-1, 3) ** 2, axis=1))))
    if moved == 0.0:
        raise PhysemeError("the target does not move any marker")
    lower, upper = responses.lower.copy(), responses.upper.copy()
    actuators = len(responses.names) - len(JAW_PARAMETERS)
    if whole_range:
        lower[:actuators], upper[:actuators] = -1.0, 1.0
    parameters = np.asarray(
        lsq_linear(responses.columns_mm, displacement, bounds=(lower, upper)).x, dtype=np.float64
    )
    residual = (responses.columns_mm @ parameters - displacement).reshape(-1, 3)
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    return 1.0 - rms / moved, parameters
