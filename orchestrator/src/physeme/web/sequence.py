"""Skin-mesh sequences for the 3D viewer: a folder format, its writer, reader and maker.

A **skin sequence** is what the viewer of ``physeme serve`` plays: the skin surface of a
face model moving over time, with the muscle activations that moved it. It is a folder
holding a manifest and raw little-endian arrays (fetched by the page as they are, no
parsing)::

    <name>/sequence.json     the manifest (below)
    <name>/triangles.u32     T × 3 uint32: vertex rows of each skin triangle, outward (CCW)
    <name>/positions.f32     F × V × 3 float32: vertex positions per frame, metres
    <name>/activations.f32   F × M float32: muscle activations per frame, each in its muscle's range

``sequence.json``::

    {
      "format": "physeme-skin-sequence", "version": 1,
      "name": "hello-world",            # shown by the viewer
      "rate_hz": 120.0,                 # frames per second
      "frame_count": F, "vertex_count": V, "triangle_count": T,
      "muscles": ["orbicularis_upper", ...],        # M names, the activation columns
      "phones": [{"label": "HH", "start_s": 0.0, "end_s": 0.08}, ...],  # optional
      "up": [0, 1, 0], "front": [0, 0, 1],          # optional: the model frame's up and
                                                    # out-of-the-face directions (these
                                                    # defaults: the generated face's)
      "source": {"kind": "forward", ...}             # optional, free-form provenance
    }

File names are fixed (not in the manifest): a sequence is the folder. Writers: this
module's :func:`write_sequence` (any F × V × 3 positions) and :func:`simulate_sequence`
(a forward simulation of an activation and jaw signal by ``physeme-worker``, the skin
as the worker reports it) and :func:`replay_sequence` (the same for a job's solved
activations of one take). Readers: :func:`read_manifest` checks the manifest and that
every array file has exactly the size it implies; :func:`read_sequence` also loads the
arrays. Bad input raises :class:`SequenceError` naming the file and the problem.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from physeme.worker import WorkerProcess

FORMAT = "physeme-skin-sequence"
VERSION = 1
MANIFEST = "sequence.json"
TRIANGLES = "triangles.u32"
POSITIONS = "positions.f32"
ACTIVATIONS = "activations.f32"
#: The array files of a sequence, as the viewer's data route serves them.
ARRAY_FILES = (TRIANGLES, POSITIONS, ACTIVATIONS)

#: A sequence's name (the folder's): letters, digits, '.', '_', '-'; 1 to 120 characters.
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,119}$")

FloatArray = npt.NDArray[np.float32]
Direction = tuple[float, float, float]
#: The generated face's frame (physeme.model.generate): y up, z out of the face.
DEFAULT_UP: Direction = (0.0, 1.0, 0.0)
DEFAULT_FRONT: Direction = (0.0, 0.0, 1.0)


class SequenceError(PhysemeError):
    """A skin sequence that cannot be written or read; the message says which and why."""


@dataclass(frozen=True)
class PhoneSpan:
    """One phone of the sequence's transcript: ``label`` over ``[start_s, end_s)``."""

    label: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class SequenceManifest:
    """The checked contents of ``sequence.json``.

    Attributes:
        path: The sequence's folder.
        name: Shown by the viewer.
        rate_hz: Frames per second (> 0).
        frame_count: F (≥ 1).
        vertex_count: V (≥ 3).
        triangle_count: T (≥ 1).
        muscles: The M activation columns' names (may be empty).
        phones: The transcript, if any, ordered by start.
        source: Free-form provenance (what made the sequence).
        up: Unit vector of the model frame pointing up (the viewer's camera up).
        front: Unit vector pointing out of the face (the viewer looks against it).
    """

    path: Path
    name: str
    rate_hz: float
    frame_count: int
    vertex_count: int
    triangle_count: int
    muscles: tuple[str, ...]
    phones: tuple[PhoneSpan, ...] = ()
    source: dict[str, Any] = field(default_factory=dict)
    up: tuple[float, float, float] = DEFAULT_UP
    front: tuple[float, float, float] = DEFAULT_FRONT

    @property
    def duration_s(self) -> float:
        """Length of the sequence in seconds: F / rate."""
        return self.frame_count / self.rate_hz

    def expected_bytes(self) -> dict[str, int]:
        """Exact size of each array file, bytes."""
        return {
            TRIANGLES: self.triangle_count * 3 * 4,
            POSITIONS: self.frame_count * self.vertex_count * 3 * 4,
            ACTIVATIONS: self.frame_count * len(self.muscles) * 4,
        }

    def to_json(self) -> dict[str, Any]:
        """The manifest as written to ``sequence.json``."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "rate_hz": self.rate_hz,
            "frame_count": self.frame_count,
            "vertex_count": self.vertex_count,
            "triangle_count": self.triangle_count,
            "muscles": list(self.muscles),
            "phones": [
                {"label": p.label, "start_s": p.start_s, "end_s": p.end_s} for p in self.phones
            ],
            "source": self.source,
            "up": list(self.up),
            "front": list(self.front),
        }


@dataclass(frozen=True)
class SkinSequence:
    """A sequence with its arrays loaded.

    Attributes:
        manifest: The checked manifest.
        triangles: T × 3 uint32 vertex rows.
        positions_m: F × V × 3 float32, metres.
        activations: F × M float32, each in its muscle's range.
    """

    manifest: SequenceManifest
    triangles: npt.NDArray[np.uint32]
    positions_m: FloatArray
    activations: FloatArray


def _positive_int(raw: dict[str, Any], key: str, minimum: int, where: Path) -> int:
    value = raw.get(key)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise SequenceError(f"{where}: {key!r} must be an integer >= {minimum}, got {value!r}")
    return value


def _phones(raw: object, where: Path) -> tuple[PhoneSpan, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise SequenceError(f"{where}: 'phones' must be a list, got {type(raw).__name__}")
    spans = []
    for i, item in enumerate(raw):
        try:
            span = PhoneSpan(str(item["label"]), float(item["start_s"]), float(item["end_s"]))
        except (KeyError, TypeError, ValueError) as error:
            raise SequenceError(
                f"{where}: phones[{i}] needs label, start_s, end_s ({error})"
            ) from None
        if not (math.isfinite(span.start_s) and math.isfinite(span.end_s)) or (
            span.end_s < span.start_s
        ):
            raise SequenceError(f"{where}: phones[{i}] has end_s before start_s or a NaN")
        spans.append(span)
    return tuple(sorted(spans, key=lambda s: s.start_s))


def _direction(raw: dict[str, Any], key: str, default: Direction, where: Path) -> Direction:
    value = raw.get(key)
    if value is None:
        return default
    try:
        vector = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        vector = np.zeros(0)
    norm = float(np.linalg.norm(vector)) if vector.shape == (3,) else 0.0
    if not math.isfinite(norm) or norm < 1e-9:
        raise SequenceError(f"{where}: {key!r} must be a non-zero 3-vector, got {value!r}")
    x, y, z = (float(c) for c in vector / norm)
    return (x, y, z)


def parse_manifest(raw: object, path: Path) -> SequenceManifest:
    """Checks a decoded ``sequence.json`` (not the array files).

    Args:
        raw: The decoded JSON.
        path: The sequence's folder (for messages and the result).

    Raises:
        SequenceError: A field is missing, of the wrong type or out of range.
    """
    where = path / MANIFEST
    if not isinstance(raw, dict):
        raise SequenceError(f"{where}: expected a JSON object")
    if raw.get("format") != FORMAT:
        raise SequenceError(f"{where}: 'format' must be {FORMAT!r}, got {raw.get('format')!r}")
    if raw.get("version") != VERSION:
        raise SequenceError(
            f"{where}: version {raw.get('version')!r} is not supported (this release reads "
            f"{VERSION})"
        )
    rate = raw.get("rate_hz")
    if (
        not isinstance(rate, (int, float))
        or isinstance(rate, bool)
        or not math.isfinite(rate)
        or rate <= 0
    ):
        raise SequenceError(f"{where}: 'rate_hz' must be a positive number, got {rate!r}")
    muscles = raw.get("muscles", [])
    if not isinstance(muscles, list) or not all(isinstance(m, str) for m in muscles):
        raise SequenceError(f"{where}: 'muscles' must be a list of names")
    source = raw.get("source", {})
    if not isinstance(source, dict):
        raise SequenceError(f"{where}: 'source' must be an object")
    name = raw.get("name", path.name)
    if not isinstance(name, str) or not name:
        raise SequenceError(f"{where}: 'name' must be a non-empty string")
    return SequenceManifest(
        path=path,
        name=name,
        rate_hz=float(rate),
        frame_count=_positive_int(raw, "frame_count", 1, where),
        vertex_count=_positive_int(raw, "vertex_count", 3, where),
        triangle_count=_positive_int(raw, "triangle_count", 1, where),
        muscles=tuple(muscles),
        phones=_phones(raw.get("phones"), where),
        source=source,
        up=_direction(raw, "up", DEFAULT_UP, where),
        front=_direction(raw, "front", DEFAULT_FRONT, where),
    )


def read_manifest(path: Path) -> SequenceManifest:
    """Reads a sequence folder's manifest and checks every array file's size.

    Raises:
        SequenceError: No manifest, invalid JSON, a bad field, a missing file or one of
            the wrong size.
    """
    where = path / MANIFEST
    try:
        raw = json.loads(where.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SequenceError(f"{path} is not a skin sequence: no {MANIFEST}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise SequenceError(f"{where}: cannot be read as JSON: {error}") from None
    manifest = parse_manifest(raw, path)
    for name, size in manifest.expected_bytes().items():
        try:
            actual = (path / name).stat().st_size
        except FileNotFoundError:
            raise SequenceError(f"{path}: {name} is missing") from None
        if actual != size:
            raise SequenceError(
                f"{path / name}: {actual} bytes, but the manifest implies {size} "
                f"(F={manifest.frame_count}, V={manifest.vertex_count}, "
                f"T={manifest.triangle_count}, M={len(manifest.muscles)})"
            )
    return manifest


def read_sequence(path: Path) -> SkinSequence:
    """Reads a whole sequence; checks the triangles index existing vertices.

    Raises:
        SequenceError: See :func:`read_manifest`; or a triangle names a vertex ≥ V.
    """
    manifest = read_manifest(path)
    triangles = np.fromfile(path / TRIANGLES, dtype="<u4").reshape(-1, 3)
    if triangles.size and int(triangles.max()) >= manifest.vertex_count:
        raise SequenceError(
            f"{path / TRIANGLES}: vertex {int(triangles.max())} out of range "
            f"(V={manifest.vertex_count})"
        )
    positions = np.fromfile(path / POSITIONS, dtype="<f4").reshape(
        manifest.frame_count, manifest.vertex_count, 3
    )
    activations = np.fromfile(path / ACTIVATIONS, dtype="<f4").reshape(
        manifest.frame_count, len(manifest.muscles)
    )
    return SkinSequence(manifest, triangles, positions, activations)


def write_sequence(
    path: Path,
    *,
    triangles: npt.ArrayLike,
    positions_m: npt.ArrayLike,
    activations: npt.ArrayLike,
    muscles: Sequence[str],
    rate_hz: float,
    name: str | None = None,
    phones: Sequence[PhoneSpan] = (),
    source: dict[str, Any] | None = None,
    up: Direction = DEFAULT_UP,
    front: Direction = DEFAULT_FRONT,
) -> SequenceManifest:
    """Writes a skin sequence folder (created if needed; the files are replaced).

    The manifest is written last, through a temporary file and a rename, so a reader
    never sees a manifest whose arrays are not complete.

    Args:
        path: The folder; its name should match :data:`NAME_PATTERN` to be listed.
        triangles: T × 3 vertex rows, outward.
        positions_m: F × V × 3, metres.
        activations: F × M, each in its muscle's range.
        muscles: M names.
        rate_hz: Frames per second.
        name: Shown by the viewer (default: the folder's name).
        phones: The transcript's phones, if known.
        source: Provenance, e.g. ``{"kind": "forward", "model": "<sha256>"}``.
        up: The model frame's up direction.
        front: The direction out of the face.

    Returns:
        The manifest written.

    Raises:
        SequenceError: Shapes disagree, a triangle names a missing vertex, or a value is
            not finite.
    """
    tri = np.asarray(triangles)
    pos = np.asarray(positions_m, dtype=np.float64)
    act = np.asarray(activations, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 1 or pos.shape[1] < 3:
        raise SequenceError(f"{path}: positions must be F × V × 3 (V >= 3), got {pos.shape}")
    frames, vertices = pos.shape[:2]
    if tri.ndim != 2 or tri.shape[1] != 3 or len(tri) < 1:
        raise SequenceError(f"{path}: triangles must be T × 3, got {tri.shape}")
    if tri.min() < 0 or tri.max() >= vertices:
        raise SequenceError(f"{path}: triangles name vertices outside 0..{vertices - 1}")
    if act.ndim != 2 or act.shape != (frames, len(muscles)):
        raise SequenceError(
            f"{path}: activations must be {frames} × {len(muscles)} (frames × muscles), "
            f"got {act.shape}"
        )
    if not (np.isfinite(pos).all() and np.isfinite(act).all()):
        raise SequenceError(f"{path}: positions and activations must be finite")
    manifest = parse_manifest(
        {
            "format": FORMAT,
            "version": VERSION,
            "name": name if name is not None else path.name,
            "rate_hz": rate_hz,
            "frame_count": frames,
            "vertex_count": vertices,
            "triangle_count": len(tri),
            "muscles": list(muscles),
            "phones": [{"label": p.label, "start_s": p.start_s, "end_s": p.end_s} for p in phones],
            "source": dict(source or {}),
            "up": list(up),
            "front": list(front),
        },
        path,
    )
    path.mkdir(parents=True, exist_ok=True)
    (path / MANIFEST).unlink(missing_ok=True)
    tri.astype("<u4").tofile(path / TRIANGLES)
    pos.astype("<f4").tofile(path / POSITIONS)
    act.astype("<f4").tofile(path / ACTIVATIONS)
    temporary = path / f".{MANIFEST}.{os.getpid()}.tmp"
    temporary.write_text(json.dumps(manifest.to_json(), indent=2) + "\n", encoding="utf-8")
    temporary.replace(path / MANIFEST)
    return manifest


def simulate_sequence(
    path: Path,
    bundle_path: Path,
    activations: npt.ArrayLike,
    jaw: npt.ArrayLike,
    *,
    rate_hz: float,
    name: str | None = None,
    phones: Sequence[PhoneSpan] = (),
    up: Direction = DEFAULT_UP,
    front: Direction = DEFAULT_FRONT,
    worker: WorkerProcess | None = None,
) -> SequenceManifest:
    """Forward-simulates a signal on a model and writes the skin's motion as a sequence.

    The worker's ``Forward`` request solves each frame's quasistatic equilibrium and
    reports the skin nodes' positions; the bundle's skin triangles are re-indexed onto
    those rows.

    Args:
        path: The sequence folder to write.
        bundle_path: A model bundle (``physeme-model build`` output).
        activations: F × #muscles, each in its muscle's range, in the model's muscle order.
        jaw: F × 3 worker jaw parameters: opening (rad), left and right slide (m).
        rate_hz: Frames per second of the signal.
        name: Shown by the viewer (default: the folder's name).
        phones: The transcript's phones, if known.
        up: The model frame's up direction (the viewer's camera up).
        front: The direction out of the face.
        worker: A started :class:`~physeme.worker.WorkerProcess` to use (default: one
            started and closed here).

    Raises:
        SequenceError: The signal's shape does not fit the model, or the worker reported
            no skin.
        WorkerError: The worker failed (see :mod:`physeme.worker.errors`).
    """
    from physeme.model.bundle import read_bundle
    from physeme.settings import WorkerSettings
    from physeme.v1 import worker_pb2 as pb
    from physeme.worker import WorkerProcess

    bundle = read_bundle(bundle_path)
    act = np.asarray(activations, dtype=np.float64)
    jaw_values = np.asarray(jaw, dtype=np.float64)
    muscles = len(bundle.muscle_names)
    if act.ndim != 2 or act.shape[1] != muscles or len(act) < 1:
        raise SequenceError(
            f"activations must be F × {muscles} (the model's muscles), got {act.shape}"
        )
    if jaw_values.shape != (len(act), 3):
        raise SequenceError(f"jaw must be {len(act)} × 3, got {jaw_values.shape}")
    request = pb.Forward(
        frames=[
            pb.ForwardInput(activations=a.tolist(), jaw=j.tolist())
            for a, j in zip(act, jaw_values, strict=True)
        ]
    )
    owned = worker is None
    process = worker if worker is not None else WorkerProcess(WorkerSettings(threads=1))
    skins: dict[int, bytes] = {}
    skin_nodes: list[int] = []
    try:
        process.start()  # a no-op when it already runs
        process.request(pb.LoadModel(path=str(bundle_path)))
        for reply in process.stream(request, lambda e: e.HasField("forward_done")):
            if reply.HasField("forward_frame"):
                skins[reply.forward_frame.frame] = reply.forward_frame.skin_positions
            elif reply.HasField("forward_done"):
                skin_nodes = list(reply.forward_done.skin_nodes)
    finally:
        if owned:
            process.close()
    if not skin_nodes or sorted(skins) != list(range(len(act))):
        raise SequenceError(
            f"the worker reported skin positions for {len(skins)} of {len(act)} frames "
            f"and {len(skin_nodes)} skin nodes"
        )
    row_of = np.full(len(bundle.nodes_m), -1, dtype=np.int64)
    row_of[np.asarray(skin_nodes)] = np.arange(len(skin_nodes))
    triangles = row_of[bundle.skin_triangles]
    if (triangles < 0).any():
        raise SequenceError(f"{bundle_path}: a skin triangle uses a node the worker did not report")
    positions = np.stack(
        [np.frombuffer(skins[f], dtype="<f4").reshape(len(skin_nodes), 3) for f in range(len(act))]
    )
    return write_sequence(
        path,
        triangles=triangles,
        positions_m=positions,
        activations=act,
        muscles=bundle.muscle_names,
        rate_hz=rate_hz,
        name=name,
        phones=phones,
        source={"kind": "forward", "model_sha256": bundle.sha256, "model": str(bundle_path)},
        up=up,
        front=front,
    )


def replay_sequence(
    session: Session,
    job_id: int,
    take_id: int,
    path: Path,
    *,
    worker: WorkerProcess | None = None,
) -> SequenceManifest:
    """Forward-simulates a job's solved activations of one take: the take, replayed.

    Reads the job's frame results of the take in frame order (activations and jaw), and
    simulates them on the job's model (:func:`simulate_sequence`). A failed frame has no
    usable solution: it holds the previous frame's values (the rest pose before any).

    Args:
        session: A store session (only read).
        job_id: The job.
        take_id: One of its takes.
        path: The sequence folder to write.
        worker: As in :func:`simulate_sequence`.

    Raises:
        SequenceError: The job has no results for that take, or they do not start at
            frame 0 and run without gaps.
        NotFoundError: No such job.
    """
    from physeme.jobs.states import FrameStatus
    from physeme.store import get_job, list_frame_results

    job = get_job(session, job_id)
    take = next((t for t in job.takes if t.id == take_id), None)
    if take is None:
        raise SequenceError(f"job {job_id} has no take {take_id}")
    rows = list_frame_results(session, job_id, take_id=take_id, limit=take.frame_count)
    frames = [row.frame for row in rows]
    if not rows or frames != list(range(len(rows))):
        raise SequenceError(
            f"job {job_id} has {len(rows)} results for take {take.name!r}, not frames "
            f"0..{len(rows) - 1} without gaps: replay a completed job"
        )
    activations = np.zeros((len(rows), job.model.muscle_count))
    jaw = np.zeros((len(rows), 3))
    held = 0
    for i, row in enumerate(rows):
        if row.status == FrameStatus.FAILED:
            held += 1
            if i:
                activations[i], jaw[i] = activations[i - 1], jaw[i - 1]
            continue
        activations[i] = row.activations_array()
        jaw[i] = row.jaw_array()
    manifest = simulate_sequence(
        path,
        Path(job.model.path),
        activations,
        jaw,
        rate_hz=take.rate_hz,
        name=f"job {job_id} · {take.name} (replay)",
        worker=worker,
    )
    source = {**manifest.source, "kind": "replay", "job_id": job_id, "take": take.name}
    source["failed_frames_held"] = held
    (path / MANIFEST).write_text(
        json.dumps({**manifest.to_json(), "source": source}, indent=2) + "\n", encoding="utf-8"
    )
    return read_manifest(path)
