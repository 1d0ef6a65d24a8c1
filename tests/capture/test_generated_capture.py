"""The generated speech capture's pieces, on the generated face through a real worker."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from physeme.capture.c3d import read_c3d, write_c3d
from physeme.capture.generated import forward_markers, head_motion, occlusion_gaps
from physeme.capture.speech import generate_speech_takes
from physeme.capture.take import MarkerTake
from physeme.model.bundle import ModelBundle, read_bundle
from physeme.settings import WorkerSettings
from physeme.v1 import worker_pb2 as pb
from physeme.worker import WorkerProcess


@pytest.fixture(scope="module")
def model(generated_face_bundle: Path) -> ModelBundle:
    return read_bundle(generated_face_bundle)


@pytest.fixture(scope="module")
def worker(model: ModelBundle) -> Iterator[WorkerProcess]:
    with WorkerProcess(WorkerSettings(request_timeout_s=300)) as process:
        process.request(pb.LoadModel(path=str(model.path)))
        yield process


def test_speech_signal_drives_the_face(
    worker: WorkerProcess, model: ModelBundle, tmp_path: Path
) -> None:
    take = generate_speech_takes(
        tmp_path, corpus_size="demo", plot=False, include_heldout=False
    )[0]
    assert list(take.muscle_names) == model.muscle_names
    # The first frames of "peep": rest, then the lips start closing for the /p/.
    frames = slice(0, 8)
    markers, failed, lip_gap = forward_markers(
        worker, model, take.activations[frames], take.jaw[frames]
    )
    assert failed == 0
    rest = model.marker_positions_m() * 1e3
    assert markers.shape == (8, len(rest), 3)
    np.testing.assert_allclose(
        markers[0], rest, atol=0.5
    )  # frame 0: a small resting tone
    motion = np.linalg.norm(markers[-1] - rest, axis=1)
    assert motion.max() > 0.05
    # The lips start closing for the /p/: the gap shrinks from its rest value.
    assert lip_gap.shape == (8,)
    assert lip_gap[-1] < lip_gap[0]


def test_head_motion_is_rigid_and_smooth() -> None:
    rng = np.random.default_rng(0)
    transforms = head_motion(240, 120.0, 3.0, 5.0, rng, np.array([0.0, 20.0, 10.0]))
    rotations = transforms[:, :3, :3]
    np.testing.assert_allclose(
        rotations @ rotations.transpose(0, 2, 1),
        np.tile(np.eye(3), (240, 1, 1)),
        atol=1e-12,
    )
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-12)
    step = np.abs(np.diff(transforms[:, :3, 3], axis=0)).max()
    assert step < 0.5  # mm per frame at 120 Hz: smooth
    assert np.abs(transforms[:, :3, 3]).max() > 0.5  # it does move


def test_occlusion_gaps_hit_the_requested_fraction() -> None:
    mask = occlusion_gaps(1000, 50, 0.02, 120.0, np.random.default_rng(3))
    assert 0.02 <= mask.mean() < 0.03
    runs = np.diff(
        np.concatenate([[0], mask[:, mask.any(axis=0)][:, 0].astype(int), [0]])
    )
    assert (runs == 1).sum() >= 1  # gaps are contiguous runs, not scattered samples


def test_c3d_round_trip_keeps_gaps(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    positions = rng.normal(0, 50, size=(30, 4, 3))
    positions[5:9, 2] = np.nan
    take = MarkerTake(
        positions=positions, marker_names=("a", "b", "c", "d"), rate_hz=120.0
    )
    back = read_c3d(write_c3d(take, tmp_path / "take.c3d"))
    assert back.rate_hz == 120.0 and back.marker_names == take.marker_names
    np.testing.assert_allclose(
        back.positions, positions, rtol=1e-6, atol=1e-4
    )  # float32
    assert np.isnan(back.positions[5:9, 2]).all()


def test_generated_capture_round_trips_through_the_importer(
    generated_face_bundle: Path, tmp_path: Path
) -> None:
    from physeme.align import read_timeline
    from physeme.capture.generated import CaptureOptions, generate_capture
    from physeme.capture.media import read_audio
    from physeme.capture.readers import read_markers

    options = CaptureOptions(max_takes=1, include_heldout=False, noise_mm=0.4, seed=5)
    [take] = generate_capture(tmp_path / "capture", generated_face_bundle, options)
    assert take.failed_frames == 0
    markers = read_markers(take.c3d_path)  # the importer reads what the generator wrote
    model = read_bundle(generated_face_bundle)
    assert markers.marker_names == tuple(model.marker_names)
    assert markers.rate_hz == 120.0 and markers.n_frames == take.frames
    assert 0.005 < markers.missing_fraction() < 0.03  # occlusion gaps, ~1%
    truth = np.load(take.truth_path)
    transforms = truth["head_transforms_mm"]
    clean = np.einsum("fij,fmj->fmi", transforms[:, :3, :3], truth["markers_model_mm"])
    clean += transforms[:, None, :3, 3]
    noise = (markers.positions - clean)[~np.isnan(markers.positions)]
    assert abs(noise.std() - 0.4) < 0.05 and abs(noise.mean()) < 0.05
    # Phone timings are the TTS's own: the TextGrid written beside the C3D is the
    # speech generator's timeline, and the audio covers it exactly.
    speech = generate_speech_takes(
        tmp_path / "again",
        corpus_size="demo",
        plot=False,
        include_heldout=False,
        seed=5,
    )[0]
    timeline = read_timeline(take.textgrid_path)
    assert [i.phone for i in timeline.intervals] == [
        i.phone for i in speech.timeline.intervals
    ]
    for got, want in zip(timeline.intervals, speech.timeline.intervals, strict=True):
        assert (
            abs(got.start_s - want.start_s) < 1e-6
            and abs(got.end_s - want.end_s) < 1e-6
        )
    audio = read_audio(take.audio_path)
    assert abs(audio.duration_s - timeline.end_s) < 1e-3
