"""The face's quasistatic response to each control, for selection weights and previews.

One forward simulation of ``1 + muscles + 3`` frames: the rest shape, then each muscle
alone at activation ``h``, then each jaw parameter alone at its step. Divided by the
step, each difference is the secant ``∂x/∂c`` of the skin and markers for control c
(a muscle or a jaw parameter), taken over ``[0, h]`` rather than at a point: the
activation range speech uses.

* **Selection weights** ``d_c`` = mean over markers of ``‖∂X_m/∂c‖`` (mm per unit of
  c): the reference's mean ``|∂X/∂a_k|``, so a muscle that moves the markers little
  counts little in the overlap cost (:func:`physeme.synth.select.build_problem`).
* **Preview** ``x(t) ≈ x_rest + Σ_c c(t) ∂x/∂c``: the controls' quasistatic shapes
  blended with the signal's own weights, without simulating — seconds for a sentence,
  to look at before the forward simulation. It ignores the interaction of muscles
  (the flesh is nonlinear), which the simulation has; the synthesis report gives the
  preview's distance from the simulation.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle
from physeme.worker.process import WorkerProcess
from physeme.worker.simulate import SimulatedSequence, SkinMesh, simulate

FloatArray = npt.NDArray[np.float64]

#: Default steps: activation (unitless), jaw opening (rad), condyle slide (m).
ACTIVATION_STEP = 0.25
JAW_STEPS: tuple[float, float, float] = (np.radians(6.0), 1.5e-3, 1.5e-3)
JAW_CHANNELS = ("jaw_opening", "jaw_slide_left", "jaw_slide_right")


@dataclasses.dataclass(frozen=True)
class ShapeBasis:
    """The secant responses of one model.

    Attributes:
        model_sha256: Which model they belong to.
        channels: Muscle names, then :data:`JAW_CHANNELS`.
        skin: The skin mesh.
        skin_rest_mm: (V, 3) simulated rest shape (activations 0, jaw closed).
        skin_response_mm: (C, V, 3) ``∂x/∂c``, mm per unit of channel c.
        marker_rest_mm: (M, 3); marker_response_mm: (C, M, 3).
    """

    model_sha256: str
    channels: tuple[str, ...]
    skin: SkinMesh
    skin_rest_mm: FloatArray
    skin_response_mm: FloatArray
    marker_rest_mm: FloatArray
    marker_response_mm: FloatArray

    def selection_weights(self) -> FloatArray:
        """(muscles + 3,) mean marker displacement per unit of each channel, mm."""
        weights: FloatArray = np.linalg.norm(self.marker_response_mm, axis=2).mean(axis=1)
        return weights

    def preview(self, activations: FloatArray, jaw: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Linear preview of a signal: ((F, V, 3) skin, (F, M, 3) markers), mm.

        Args:
            activations: (F, muscles). jaw: (F, 3) rad, m, m.
        """
        controls = np.concatenate([activations, jaw], axis=1)
        if controls.shape[1] != len(self.channels):
            raise PhysemeError(
                f"signal has {controls.shape[1]} channels; the basis {len(self.channels)}"
            )
        skin = self.skin_rest_mm + np.einsum("fc,cvk->fvk", controls, self.skin_response_mm)
        markers = self.marker_rest_mm + np.einsum("fc,cmk->fmk", controls, self.marker_response_mm)
        return skin, markers

    def save(self, path: Path) -> Path:
        """Writes the basis as one ``.npz`` (reused while the model's hash matches)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            meta=json.dumps({"model_sha256": self.model_sha256, "channels": self.channels}),
            node_ids=self.skin.node_ids,
            triangles=self.skin.triangles,
            skin_rest_mm=self.skin_rest_mm,
            skin_response_mm=self.skin_response_mm.astype(np.float32),
            marker_rest_mm=self.marker_rest_mm,
            marker_response_mm=self.marker_response_mm,
        )
        return path

    @staticmethod
    def load(path: Path, model: ModelBundle) -> ShapeBasis | None:
        """The basis saved at ``path`` if it belongs to ``model``, else None."""
        if not path.is_file():
            return None
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            if meta["model_sha256"] != model.sha256:
                return None
            skin = SkinMesh.of(model)
            return ShapeBasis(
                model_sha256=model.sha256,
                channels=tuple(meta["channels"]),
                skin=skin,
                skin_rest_mm=data["skin_rest_mm"],
                skin_response_mm=data["skin_response_mm"].astype(np.float64),
                marker_rest_mm=data["marker_rest_mm"],
                marker_response_mm=data["marker_response_mm"],
            )


def control_steps(model: ModelBundle, activation_step: float = ACTIVATION_STEP) -> FloatArray:
    """(1 + C, C) the controls of the basis frames: rest, then one channel at a time."""
    muscles = len(model.muscle_names)
    steps = np.concatenate([np.full(muscles, activation_step), JAW_STEPS])
    return np.vstack([np.zeros(len(steps)), np.diag(steps)])


def compute_basis(
    worker: WorkerProcess,
    model: ModelBundle,
    activation_step: float = ACTIVATION_STEP,
) -> ShapeBasis:
    """Simulates the basis frames on a worker with ``model`` loaded (about C Newton solves).

    Raises:
        PhysemeError: A basis frame did not converge (its response would be wrong).
    """
    muscles = len(model.muscle_names)
    controls = control_steps(model, activation_step)
    run: SimulatedSequence = simulate(worker, model, controls[:, :muscles], controls[:, muscles:])
    if not run.converged.all():
        bad = [int(i) for i in np.flatnonzero(~run.converged)]
        raise PhysemeError(f"basis frames {bad} did not converge")
    steps = np.diag(controls[1:])
    skin_response = (run.skin_mm[1:] - run.skin_mm[0]) / steps[:, None, None]
    marker_response = (run.markers_mm[1:] - run.markers_mm[0]) / steps[:, None, None]
    return ShapeBasis(
        model_sha256=model.sha256,
        channels=(*model.muscle_names, *JAW_CHANNELS),
        skin=run.skin,
        skin_rest_mm=run.skin_mm[0],
        skin_response_mm=skin_response,
        marker_rest_mm=run.markers_mm[0],
        marker_response_mm=marker_response,
    )


def basis_for(worker: WorkerProcess, model: ModelBundle, cache: Path) -> ShapeBasis:
    """The model's basis from ``cache`` when it is there and current, else computed and saved."""
    found = ShapeBasis.load(cache, model)
    if found is not None:
        return found
    basis = compute_basis(worker, model)
    basis.save(cache)
    return basis
