"""The generated speech capture: the demo's input, since no real speech mocap ships.

Pipeline per take: the speech side (:mod:`physeme.capture.speech`: a word's
audio, its TTS phone timings and the ground-truth activation and jaw signals
at 120 Hz) is forward-simulated on a face model through a worker (Forward
request, each frame warm-started from the previous one); the model's markers
are then moved by a smooth rigid head motion, given Gaussian noise and
occlusion gaps, and written as a real C3D file beside the WAV, the transcript
and a TextGrid of the phones. The ground truth (activations, jaw, head
transforms, noise-free markers) is kept aside in ``<take>.truth.npz`` for
validation. Simulate on a finer model than the one the inverse will use, so
that the validation is free of inverse crime.
"""

from __future__ import annotations

import functools
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from physeme.capture.c3d import write_c3d
from physeme.capture.speech import FRAME_RATE_HZ, SpeechTake, generate_speech_takes
from physeme.capture.take import MarkerTake
from physeme.errors import PhysemeError
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.model.lips import LipGap
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess
from physeme.worker.simulate import simulate

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CaptureOptions:
    """How the generated capture is made.

    Attributes:
        corpus_size: "demo" (38 words × 2) or "full" (144 words × 3).
        max_takes: Use only the first N corpus takes (None = all), for quick runs.
        include_heldout: Also simulate the held-out words (ground truth for synthesis).
        words: Only the corpus takes of these words (None: all).
        heldout: Only these held-out words (None: all).
        rate_hz: Capture rate: 120 Hz (the speech signals' own rate) or a divisor of it
            (60, 40, 30 ...): every k-th sample of the 120 Hz signals, which is exactly
            the signal at that rate.
        noise_mm: Standard deviation of the per-axis marker noise, mm (0.3–0.5 is
            typical of optical systems).
        head_rotation_deg: Amplitude of the smooth rigid head rotation, degrees.
        head_translation_mm: Amplitude of the head translation, mm.
        gap_fraction: Fraction of marker samples lost to occlusion gaps.
        seed: Seed of the speech variation, head motion, noise and gaps.
    """

    corpus_size: Literal["demo", "full"] = "demo"
    max_takes: int | None = None
    include_heldout: bool = True
    words: tuple[str, ...] | None = None
    heldout: tuple[str, ...] | None = None
    rate_hz: float = 120.0
    noise_mm: float = 0.4
    head_rotation_deg: float = 3.0
    head_translation_mm: float = 5.0
    gap_fraction: float = 0.01
    seed: int = 0


@dataclass(frozen=True)
class GeneratedTake:
    """One written take: the files and a few figures."""

    name: str
    split: str
    frames: int
    c3d_path: Path
    audio_path: Path
    transcript_path: Path
    textgrid_path: Path
    truth_path: Path
    failed_frames: int


def jaw_to_worker(jaw_deg_mm: FloatArray) -> FloatArray:
    """(F, 3) opening (deg), slides (mm) → the worker's units: rad, m, m."""
    return np.column_stack(
        [np.radians(jaw_deg_mm[:, 0]), jaw_deg_mm[:, 1] * 1e-3, jaw_deg_mm[:, 2] * 1e-3]
    )


def forward_markers(
    worker: WorkerProcess,
    model: ModelBundle,
    activations: FloatArray,
    jaw_deg_mm: FloatArray,
    on_frame: Callable[[int], None] | None = None,
) -> tuple[FloatArray, int, FloatArray]:
    """Quasistatic marker trajectories for an activation and jaw signal.

    Args:
        activations: F × #muscles in [0, 1], in the model's muscle order.
        jaw_deg_mm: F × 3: opening (degrees), left and right condyle slide (mm).

    Returns:
        (F × #markers × 3 marker positions in mm in the model frame, failed frames,
        F lip gaps in mm — see :class:`~physeme.model.lips.LipGap`; NaN when the model
        has no stomion landmark).
    """
    run = simulate(worker, model, activations, jaw_to_worker(jaw_deg_mm), on_frame)
    try:
        lips = LipGap.of(model).on_skin(run.skin.node_ids)
        gap = lips.gap_mm(run.skin_mm)
    except PhysemeError:
        gap = np.full(run.frame_count, np.nan)
    return run.markers_mm, int((~run.converged).sum()), gap


def _rotation(axis_angle: FloatArray) -> FloatArray:
    angle = float(np.linalg.norm(axis_angle))
    if angle < 1e-12:
        return np.eye(3)
    k = axis_angle / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rotation: FloatArray = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    return rotation


def head_motion(
    frames: int,
    rate_hz: float,
    rotation_deg: float,
    translation_mm: float,
    rng: np.random.Generator,
    center_mm: FloatArray,
) -> FloatArray:
    """Smooth random rigid head motion: F × 4 × 4 capture_from_model transforms (mm).

    Sums of a few low-frequency sinusoids (0.1–1.5 Hz) per rotation and translation
    component, rotating about ``center_mm`` (the head's centre, not the origin).
    """
    t = np.arange(frames) / rate_hz
    transforms = np.tile(np.eye(4), (frames, 1, 1))
    components = np.zeros((frames, 6))
    for c in range(6):
        for _ in range(3):
            freq = rng.uniform(0.1, 1.5)
            components[:, c] += np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)) / 3
    for f in range(frames):
        r = _rotation(np.radians(rotation_deg) * components[f, :3])
        transforms[f, :3, :3] = r
        transforms[f, :3, 3] = center_mm - r @ center_mm + translation_mm * components[f, 3:]
    return transforms


def occlusion_gaps(
    frames: int, markers: int, fraction: float, rate_hz: float, rng: np.random.Generator
) -> npt.NDArray[np.bool_]:
    """F × M mask of missing samples: gaps of 50–400 ms at random markers and times."""
    missing = np.zeros((frames, markers), dtype=bool)
    target = fraction * frames * markers
    while missing.sum() < target:
        length = int(rng.uniform(0.05, 0.4) * rate_hz)
        start = int(rng.integers(0, max(1, frames - length)))
        missing[start : start + length, int(rng.integers(0, markers))] = True
    return missing


def _report(progress: Callable[[str, int, int], None], name: str, total: int, frame: int) -> None:
    progress(name, frame + 1, total)


def _stride(rate_hz: float) -> int:
    """Samples of the 120 Hz speech signals per capture frame."""
    stride = FRAME_RATE_HZ / rate_hz
    if rate_hz <= 0 or abs(stride - round(stride)) > 1e-9:
        raise PhysemeError(f"capture rate {rate_hz} Hz must divide {FRAME_RATE_HZ:g} Hz")
    return round(stride)


def generate_capture(
    out: Path,
    model_path: Path,
    options: CaptureOptions | None = None,
    worker: WorkerProcess | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[GeneratedTake]:
    """Writes the generated capture into ``out`` and returns its takes.

    Args:
        out: Output directory: ``<take>.c3d/.wav/.txt/.TextGrid/.truth.npz`` per take
            under ``corpus/`` and ``heldout/``, and ``capture.json`` (an index).
        model_path: The model bundle to simulate on (use a finer one than the
            inverse's).
        progress: Called as (take name, frames done, frames of that take).
    """
    options = options or CaptureOptions()
    rng = np.random.default_rng(options.seed)
    model = read_bundle(model_path)
    speech_dir = out / "speech"
    stride = _stride(options.rate_hz)
    speech: list[SpeechTake] = generate_speech_takes(
        speech_dir,
        corpus_size=options.corpus_size,
        seed=options.seed,
        plot=False,
        include_heldout=options.include_heldout,
        words=options.words,
        heldout=options.heldout,
    )
    corpus = [s for s in speech if s.split == "corpus"]
    heldout = [s for s in speech if s.split == "heldout"]
    if options.max_takes is not None:
        corpus = corpus[: options.max_takes]
    rest_mm = model.marker_positions_m() * 1e3
    center_mm = rest_mm.mean(axis=0) - np.array([0.0, 0.0, 80.0])  # ~ the head's centre
    owned = worker is None
    process = worker or WorkerProcess()
    written: list[GeneratedTake] = []
    try:
        process.request(pb.LoadModel(path=str(model.path)))
        for take in [*corpus, *heldout]:
            activations, jaw = take.activations[::stride], take.jaw[::stride]
            frames = len(activations)
            on_frame = (
                None
                if progress is None
                else functools.partial(_report, progress, take.name, frames)
            )
            clean, failed, lip_gap = forward_markers(process, model, activations, jaw, on_frame)
            transforms = head_motion(
                frames,
                options.rate_hz,
                options.head_rotation_deg,
                options.head_translation_mm,
                rng,
                center_mm,
            )
            moved = np.einsum("fij,fmj->fmi", transforms[:, :3, :3], clean)
            moved += transforms[:, None, :3, 3]
            noisy = moved + rng.normal(0.0, options.noise_mm, size=moved.shape)
            noisy[
                occlusion_gaps(frames, noisy.shape[1], options.gap_fraction, options.rate_hz, rng)
            ] = np.nan
            folder = out / take.split
            folder.mkdir(parents=True, exist_ok=True)
            stem = folder / take.name
            marker_take = MarkerTake(
                positions=noisy,
                marker_names=tuple(model.marker_names),
                rate_hz=options.rate_hz,
                source_units="mm",
            )
            write_c3d(marker_take, stem.with_suffix(".c3d"))
            for source, suffix in (
                (take.audio_path, ".wav"),
                (take.transcript_path, ".txt"),
                (take.textgrid_path, ".TextGrid"),
            ):
                shutil.copyfile(source, stem.with_suffix(suffix))
            truth = stem.with_suffix(".truth.npz")
            np.savez_compressed(
                truth,
                activations=activations,
                jaw_deg_mm=jaw,
                head_transforms_mm=transforms,
                markers_model_mm=clean,
                lip_gap_mm=lip_gap,
                muscle_names=np.array(model.muscle_names),
                rate_hz=options.rate_hz,
            )
            written.append(
                GeneratedTake(
                    name=take.name,
                    split=take.split,
                    frames=frames,
                    c3d_path=stem.with_suffix(".c3d"),
                    audio_path=stem.with_suffix(".wav"),
                    transcript_path=stem.with_suffix(".txt"),
                    textgrid_path=stem.with_suffix(".TextGrid"),
                    truth_path=truth,
                    failed_frames=failed,
                )
            )
    finally:
        if owned:
            process.close()
    index = {
        "model": str(model.path),
        "model_sha256": model.sha256,
        "options": options.__dict__,
        "takes": [
            {
                "name": t.name,
                "split": t.split,
                "frames": t.frames,
                "c3d": str(t.c3d_path.relative_to(out)),
                "failed_frames": t.failed_frames,
            }
            for t in written
        ],
    }
    (out / "capture.json").write_text(json.dumps(index, indent=1))
    return written
