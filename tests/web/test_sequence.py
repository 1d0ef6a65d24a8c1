"""The skin-sequence format of the viewer: write, read, refuse bad input; a real forward run.

``simulate_sequence`` is checked against the model itself: at zero activation and jaw the
skin is the bundle's rest skin (same triangles, same corners), and an activated frame
moves it; the arrays on disk are exactly what the manifest says.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from physeme.model.bundle import read_bundle
from physeme.web import (
    PhoneSpan,
    SequenceError,
    read_manifest,
    read_sequence,
    write_sequence,
)
from physeme.web import sequence as seq

TRIANGLES = np.array([[0, 1, 2], [0, 2, 3]])
REST = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float) * 1e-2


def _write(folder: Path, frames: int = 4, **extra: Any) -> seq.SequenceManifest:
    positions = np.stack([REST + [0, 0, 1e-3 * f] for f in range(frames)])
    return write_sequence(
        folder,
        triangles=TRIANGLES,
        positions_m=positions,
        activations=np.full((frames, 2), 0.25),
        muscles=["a", "b"],
        rate_hz=60.0,
        **extra,
    )


def test_round_trip(tmp_path: Path) -> None:
    phones = [PhoneSpan("s", 0.02, 0.05), PhoneSpan("pau", 0.0, 0.02)]
    written = _write(tmp_path / "one", phones=phones, up=(0, 0, 2), front=(0, -1, 0))
    loaded = read_sequence(tmp_path / "one")
    assert loaded.manifest == written
    assert loaded.manifest.up == (0.0, 0.0, 1.0), "directions are normalised"
    assert [p.label for p in loaded.manifest.phones] == ["pau", "s"], (
        "phones sorted by start"
    )
    assert loaded.triangles.tolist() == TRIANGLES.tolist()
    assert (
        loaded.positions_m.shape == (4, 4, 3) and loaded.positions_m.dtype == np.float32
    )
    assert np.allclose(loaded.positions_m[3], REST + [0, 0, 3e-3])
    assert loaded.manifest.duration_s == pytest.approx(4 / 60)
    sizes = {p.name: p.stat().st_size for p in (tmp_path / "one").iterdir()}
    assert (
        sizes["positions.f32"] == 4 * 4 * 3 * 4 and sizes["triangles.u32"] == 2 * 3 * 4
    )
    assert not [name for name in sizes if name.endswith(".tmp")]
    manifest = json.loads((tmp_path / "one" / "sequence.json").read_text())
    assert manifest["format"] == "physeme-skin-sequence" and manifest["version"] == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"format": "obj"}, "'format' must be"),
        ({"version": 2}, "version 2 is not supported"),
        ({"rate_hz": 0}, "'rate_hz' must be a positive number"),
        ({"frame_count": "4"}, "'frame_count' must be an integer"),
        ({"muscles": ["a", 1]}, "'muscles' must be a list of names"),
        ({"up": [0, 0, 0]}, "'up' must be a non-zero 3-vector"),
        (
            {"phones": [{"label": "s", "start_s": 1, "end_s": 0}]},
            "end_s before start_s",
        ),
        ({"frame_count": 5}, "positions.f32: 192 bytes, but the manifest implies 240"),
    ],
)
def test_bad_manifests_are_refused_with_what_and_where(
    tmp_path: Path, change: dict[str, Any], message: str
) -> None:
    _write(tmp_path / "s")
    path = tmp_path / "s" / "sequence.json"
    manifest = json.loads(path.read_text())
    manifest.update(change)
    path.write_text(json.dumps(manifest))
    with pytest.raises(SequenceError, match=message):
        read_manifest(tmp_path / "s")


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(SequenceError, match="no sequence.json"):
        read_manifest(tmp_path)
    _write(tmp_path / "s")
    (tmp_path / "s" / "activations.f32").unlink()
    with pytest.raises(SequenceError, match="activations.f32 is missing"):
        read_manifest(tmp_path / "s")
    (tmp_path / "s" / "sequence.json").write_text("{not json")
    with pytest.raises(SequenceError, match="cannot be read as JSON"):
        read_manifest(tmp_path / "s")


def test_out_of_range_triangles_are_refused_on_read(tmp_path: Path) -> None:
    _write(tmp_path / "s")
    np.array([[0, 1, 9], [0, 2, 3]], dtype="<u4").tofile(
        tmp_path / "s" / "triangles.u32"
    )
    with pytest.raises(SequenceError, match="vertex 9 out of range"):
        read_sequence(tmp_path / "s")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"triangles": np.array([[0, 1, 4]])}, "outside 0..3"),
        ({"positions_m": np.zeros((2, 4, 2))}, "F × V × 3"),
        ({"activations": np.zeros((3, 2))}, "activations must be 2 × 2"),
        ({"positions_m": np.full((2, 4, 3), np.nan)}, "must be finite"),
    ],
)
def test_bad_arrays_are_refused_on_write(
    tmp_path: Path, kwargs: dict[str, Any], message: str
) -> None:
    arguments: dict[str, Any] = {
        "triangles": TRIANGLES,
        "positions_m": np.stack([REST, REST]),
        "activations": np.zeros((2, 2)),
        "muscles": ["a", "b"],
        "rate_hz": 30.0,
        **kwargs,
    }
    with pytest.raises(SequenceError, match=message):
        write_sequence(tmp_path / "s", **arguments)
    assert not (tmp_path / "s" / "sequence.json").exists()


def test_simulate_sequence_on_the_tiny_face(tiny_model: Any, tmp_path: Path) -> None:
    from physeme.web import simulate_sequence

    frames = 5
    activations = np.zeros((frames, tiny_model.muscles))
    activations[2:, 0] = [0.3, 0.6, 0.9]
    jaw = np.zeros((frames, 3))
    manifest = simulate_sequence(
        tmp_path / "sim", tiny_model.path, activations, jaw, rate_hz=120.0, name="tiny"
    )
    loaded = read_sequence(tmp_path / "sim")
    assert loaded.manifest == manifest
    assert manifest.frame_count == frames and manifest.source["kind"] == "forward"
    bundle = read_bundle(tiny_model.path)
    assert manifest.muscles == tuple(bundle.muscle_names)
    assert manifest.triangle_count == len(bundle.skin_triangles)
    assert manifest.vertex_count == len(np.unique(bundle.skin_triangles))
    # Rest frame = the bundle's rest skin, corner by corner of every triangle.
    corners = loaded.positions_m[0][loaded.triangles]
    assert np.allclose(corners, bundle.nodes_m[bundle.skin_triangles], atol=1e-6)
    moved = np.linalg.norm(loaded.positions_m - loaded.positions_m[0], axis=2).max(
        axis=1
    )
    assert moved[1] < 1e-6, "no activation, no motion"
    assert 0 < moved[2] < moved[3] < moved[4], "more activation, more motion"
    assert np.allclose(loaded.activations, activations)
    with pytest.raises(SequenceError, match="activations must be F × 2"):
        simulate_sequence(
            tmp_path / "bad",
            tiny_model.path,
            np.zeros((3, 5)),
            np.zeros((3, 3)),
            rate_hz=30.0,
        )


def test_replay_sequence_of_a_jobs_results(tiny_model: Any, tmp_path: Path) -> None:
    from physeme.jobs import FrameStatus
    from physeme.store import (
        FrameRow,
        TakeSpec,
        create_job,
        make_engine,
        make_session_factory,
        register_capture,
        register_model,
        upgrade_to_head,
        upsert_frame_results,
    )
    from physeme.web import replay_sequence, simulate_sequence

    engine = make_engine(f"sqlite:///{tmp_path / 'store.db'}")
    upgrade_to_head(engine)
    sessions = make_session_factory(engine)
    frames = 6
    activations = np.linspace(0.0, 0.5, frames * 2).reshape(frames, 2)
    jaw = np.zeros((frames, 3))
    jaw[:, 0] = np.linspace(0, 0.04, frames)
    with sessions.begin() as session:
        model, _ = register_model(
            session,
            name="tiny",
            content_hash=tiny_model.sha256,
            path=str(tiny_model.path),
            node_count=tiny_model.nodes,
            element_count=tiny_model.tets,
            muscle_count=tiny_model.muscles,
            marker_count=len(tiny_model.marker_names),
        )
        capture, _ = register_capture(
            session,
            name="c",
            content_hash="e" * 64,
            path=str(tmp_path),
            takes=[TakeSpec("t", "f" * 64, str(tmp_path / "t"), frames, 100.0, 8)],
        )
        take_id = capture.takes[0].id
        job, _ = create_job(
            session,
            idempotency_key="replay",
            kind="inverse",
            model_id=model.id,
            take_ids=[take_id],
            capture_id=capture.id,
        )
        job_id = job.id

        def rows(numbers: range) -> list[FrameRow]:
            return [
                FrameRow(
                    job_id=job_id,
                    take_id=take_id,
                    frame=f,
                    status=FrameStatus.FAILED if f == 3 else FrameStatus.CONVERGED,
                    activations=activations[f],
                    jaw=jaw[f],
                    head_pose=None,
                    marker_rms_mm=0.1,
                    marker_max_mm=0.2,
                    lm_iterations=1,
                    newton_iterations=1,
                    seconds=0.1,
                )
                for f in numbers
            ]

        upsert_frame_results(session, rows(range(2)))
    with sessions() as session, pytest.raises(SequenceError, match="not frames"):
        upsert_frame_results(session, rows(range(4, 5)))
        session.flush()
        replay_sequence(session, job_id, take_id, tmp_path / "gap")
    with sessions.begin() as session:
        upsert_frame_results(session, rows(range(2, frames)))
    with sessions() as session:
        replayed = replay_sequence(session, job_id, take_id, tmp_path / "replay")
    assert (
        replayed.source["kind"] == "replay"
        and replayed.source["failed_frames_held"] == 1
    )
    assert replayed.rate_hz == 100.0 and replayed.frame_count == frames
    # The failed frame 3 holds frame 2's solution.
    held_a, held_jaw = activations.copy(), jaw.copy()
    held_a[3], held_jaw[3] = held_a[2], held_jaw[2]
    simulate_sequence(
        tmp_path / "direct", tiny_model.path, held_a, held_jaw, rate_hz=100.0
    )
    got, want = read_sequence(tmp_path / "replay"), read_sequence(tmp_path / "direct")
    assert np.allclose(got.activations, held_a.astype(np.float32))
    assert np.allclose(got.positions_m, want.positions_m, atol=1e-6)
    assert np.allclose(got.positions_m[3], got.positions_m[2], atol=1e-6)
    assert not np.allclose(got.positions_m[4], got.positions_m[2], atol=1e-6)
    engine.dispose()
