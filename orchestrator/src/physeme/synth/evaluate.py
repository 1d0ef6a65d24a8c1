"""How close synthesized speech is to the truth: markers, and lip closure on bilabials.

The truth is a take generated for the same word (``<take>.truth.npz`` of the generated
capture: noise-free markers in the model frame and the lip gap per frame, simulated on
its own — finer — model). Both are sampled from time 0 at the same rate, so frame k of
one is frame k of the other. Compared over the non-rigid markers (the rigid ones do not
move with speech):

* ``marker_rms_mm``: RMS over frames and markers of ‖synthesized − truth‖;
* ``truth_motion_rms_mm``: RMS of the truth's own motion from its first frame (the
  scale: a synthesis that did nothing would score about this);
* per bilabial (p, b, m) of the timeline: the smallest lip gap over its body, in the
  synthesis and in the truth, and whether the synthesis reaches closure
  (gap ≤ ``closure_mm``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from physeme.align.phones import Phone
from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle
from physeme.model.lips import LipGap
from physeme.synth.pipeline import SynthResult

FloatArray = npt.NDArray[np.float64]

BILABIALS = frozenset({Phone.P, Phone.B, Phone.M})

#: Lips count as closed at or below this gap, mm (0 = touching).
CLOSURE_MM = 0.5


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Synthesis vs truth (see the module docs)."""

    frames: int
    marker_rms_mm: float
    truth_motion_rms_mm: float
    per_frame_rms_mm: FloatArray
    bilabials: tuple[dict[str, Any], ...]

    @property
    def bilabials_closed(self) -> int:
        """Bilabials whose synthesized gap reached closure."""
        return sum(bool(b["closed"]) for b in self.bilabials)

    def to_json(self) -> dict[str, Any]:
        """The figures as JSON."""
        return {
            "frames": self.frames,
            "marker_rms_mm": round(self.marker_rms_mm, 4),
            "truth_motion_rms_mm": round(self.truth_motion_rms_mm, 4),
            "bilabials": list(self.bilabials),
            "bilabials_closed": self.bilabials_closed,
        }


def compare_with_truth(
    result: SynthResult, model: ModelBundle, truth_path: Path, closure_mm: float = CLOSURE_MM
) -> Comparison:
    """Compares a synthesis with the generated truth of the same word.

    Raises:
        PhysemeError: The truth's rate or marker count does not match the synthesis.
    """
    with np.load(truth_path) as truth:
        truth_markers = truth["markers_model_mm"]
        truth_rate = float(truth["rate_hz"])
        truth_gap = truth["lip_gap_mm"] if "lip_gap_mm" in truth.files else None
    if abs(truth_rate - result.blended.rate_hz) > 1e-6:
        raise PhysemeError(
            f"truth at {truth_rate} Hz, synthesis at {result.blended.rate_hz} Hz: resynthesize "
            "at the truth's rate"
        )
    synthesized = result.markers_mm
    if truth_markers.shape[1] != synthesized.shape[1]:
        raise PhysemeError(
            f"truth has {truth_markers.shape[1]} markers, the synthesis {synthesized.shape[1]}"
        )
    frames = min(len(truth_markers), len(synthesized))
    moving = ~np.asarray(model.marker_rigid, dtype=bool)
    difference = synthesized[:frames, moving] - truth_markers[:frames, moving]
    per_frame = np.sqrt(np.mean(np.sum(difference**2, axis=2), axis=1))
    motion = truth_markers[:frames, moving] - truth_markers[:1, moving]
    lips = LipGap.of(model).on_skin(result.skin.node_ids)
    gap = lips.gap_mm(result.skin_mm)
    times = result.times_s
    bilabials = []
    for interval in result.timeline.intervals:
        if interval.phone not in BILABIALS:
            continue
        inside = np.flatnonzero((times >= interval.start_s) & (times < interval.end_s))
        if len(inside) == 0:  # shorter than a frame: the nearest frame
            inside = np.array([int(np.argmin(np.abs(times - interval.start_s)))])
        window = np.arange(max(0, inside[0] - 1), min(len(gap), inside[-1] + 2))
        synth_gap = float(gap[window].min())
        truth_window = window[window < frames]
        bilabials.append(
            {
                "phone": interval.phone.value,
                "start_s": round(interval.start_s, 4),
                "end_s": round(interval.end_s, 4),
                "synth_min_gap_mm": round(synth_gap, 3),
                "truth_min_gap_mm": None
                if truth_gap is None or len(truth_window) == 0
                else round(float(truth_gap[truth_window].min()), 3),
                "rest_gap_mm": round(lips.rest_gap_mm, 3),
                "closed": synth_gap <= closure_mm,
            }
        )
    return Comparison(
        frames=frames,
        marker_rms_mm=float(np.sqrt(np.mean(per_frame**2))),
        truth_motion_rms_mm=float(np.sqrt(np.mean(np.sum(motion**2, axis=2)))),
        per_frame_rms_mm=per_frame,
        bilabials=tuple(bilabials),
    )
