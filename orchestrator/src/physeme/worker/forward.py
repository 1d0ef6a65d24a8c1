"""Forward simulation requests for ``physeme-worker``: quasistatic or dynamic, with contact.

What this module promises:

* :func:`build_forward_request` turns an activation and jaw signal plus the
  time integration, contact and rigid-object choices into a validated
  ``physeme.v1.Forward`` message (bad input raises :class:`PhysemeError` naming
  the field before anything is sent). Units are the worker's: activations
  in each muscle's range ([0, 1]; [−t, 1 − t] for a resting tone t), jaw = (opening rad, left slide m, right slide m), lengths in metres.
* :func:`run_forward` sends it on a :class:`WorkerProcess` and gathers the
  streamed frames into a :class:`ForwardResult` (numpy arrays, frame order).
* :func:`read_obj` / :func:`read_object_path` read an object mesh and its
  rigid trajectory from files, for ``physeme synth ... --object``.

Modes (see worker.proto ``Forward.Mode``): ``quasistatic`` solves each frame's
equilibrium; ``backward_euler`` and ``newmark`` integrate the flesh's
dynamics (lumped mass, Rayleigh damping) with ``substeps`` time steps per
frame. Contact (lip–lip, lip–teeth, objects) is a penalty energy in the same
Newton solve; :class:`Contact` defaults are those of synthesis (on), while a
request without ``contact`` has none (the inverse's default).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator

from physeme.errors import PhysemeError
from physeme.v1 import worker_pb2 as pb
from physeme.worker.process import WorkerProcess

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class ForwardMode(str, Enum):
    """Time integration of a forward simulation."""

    QUASISTATIC = "quasistatic"
    BACKWARD_EULER = "backward_euler"
    NEWMARK = "newmark"


_MODE_PB = {
    ForwardMode.QUASISTATIC: pb.Forward.QUASISTATIC,
    ForwardMode.BACKWARD_EULER: pb.Forward.BACKWARD_EULER,
    ForwardMode.NEWMARK: pb.Forward.NEWMARK,
}


class Dynamics(BaseModel):
    """Mass, damping and time steps of the dynamic modes (unset = worker defaults)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    substeps: int = Field(default=4, ge=1, le=1000, description="Time steps per frame.")
    rayleigh_mass_per_s: float | None = Field(
        default=None, ge=0, description="α of D = αM + βK, 1/s (worker default 10)."
    )
    rayleigh_stiffness_s: float | None = Field(
        default=None, ge=0, description="β of D = αM + βK, s (worker default 0.002)."
    )
    default_density_kg_m3: float = Field(
        default=1040.0, gt=0, description="Density of material regions whose bundle has none."
    )
    start_at_first_frame_equilibrium: bool = False


class Contact(BaseModel):
    """Penalty contact settings; the defaults are synthesis's (everything on)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    self_contact: bool = Field(default=True, description="Lip against lip.")
    teeth: bool = Field(default=True, description="Lips against teeth (maxilla and mandible).")
    stiffness_pa_per_m2: float = Field(
        default=1e12, gt=0, description="k of the energy k·A·p³/3 (pressure k·p² at depth p)."
    )
    max_depth_m: float = Field(default=2e-3, gt=0, description="Deeper self contacts are ignored.")
    teeth_gap_m: float = Field(default=3e-4, gt=0, description="Teeth behind the lips at rest.")


class RigidObject(BaseModel):
    """A rigid triangle mesh and where it is at each frame.

    ``poses`` holds model_from_object transforms: one (a still object) or one
    per frame, each a 4 × 4 rigid matrix in metres. ``attached_to = "jaw"``
    makes the poses relative to the mandible (they move with the jaw).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    name: str
    vertices_m: FloatArray
    triangles: IntArray
    poses: FloatArray
    attached_to: Literal["world", "jaw"] = "world"

    @field_validator("vertices_m")
    @classmethod
    def _vertices(cls, v: FloatArray) -> FloatArray:
        v = np.asarray(v, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.isfinite(v).all():
            raise ValueError(f"vertices_m must be V × 3 finite metres (V ≥ 3), got {v.shape}")
        return v

    @field_validator("triangles")
    @classmethod
    def _triangles(cls, t: IntArray) -> IntArray:
        t = np.asarray(t, dtype=np.int64)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) < 1 or (t < 0).any():
            raise ValueError(f"triangles must be T × 3 non-negative indices, got {t.shape}")
        return t

    @field_validator("poses")
    @classmethod
    def _poses(cls, p: FloatArray) -> FloatArray:
        p = np.asarray(p, dtype=np.float64)
        if p.ndim == 2:
            p = p[None]
        if p.ndim != 3 or p.shape[1:] != (4, 4) or len(p) < 1 or not np.isfinite(p).all():
            raise ValueError(f"poses must be 4 × 4 or N × 4 × 4 finite matrices, got {p.shape}")
        rotation = p[:, :3, :3]
        orthogonal = np.abs(np.einsum("nji,njk->nik", rotation, rotation) - np.eye(3)).max()
        if orthogonal > 1e-6 or (np.linalg.det(rotation) < 0).any():
            raise ValueError("poses must be rigid: their 3 × 3 part a rotation")
        if np.abs(p[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 0:
            raise ValueError("poses must have the last row 0 0 0 1")
        return p


def read_obj(path: Path, scale: float = 1e-3) -> tuple[FloatArray, IntArray]:
    """Vertices (× ``scale``, default mm → m) and triangles of a Wavefront OBJ.

    Polygons are fanned into triangles; texture and normal indices are ignored.
    """
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise PhysemeError(f"cannot read OBJ file {path}: {e}") from e
    for number, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                vertices.append([float(x) for x in parts[1:4]])
                if len(vertices[-1]) != 3:
                    raise ValueError("a vertex needs 3 coordinates")
            elif parts[0] == "f":
                indices = [int(token.split("/")[0]) for token in parts[1:]]
                indices = [i - 1 if i > 0 else len(vertices) + i for i in indices]
                if len(indices) < 3:
                    raise ValueError("a face needs at least 3 vertices")
                faces += [
                    [indices[0], indices[k], indices[k + 1]] for k in range(1, len(indices) - 1)
                ]
        except ValueError as e:
            raise PhysemeError(f"{path}:{number}: {e}") from e
    if len(vertices) < 3 or not faces:
        raise PhysemeError(f"{path}: an object needs at least 3 vertices and one face")
    v = np.asarray(vertices, dtype=np.float64) * scale
    t = np.asarray(faces, dtype=np.int64)
    if t.max() >= len(v) or t.min() < 0:
        raise PhysemeError(f"{path}: a face refers to a vertex that does not exist")
    return v, t


def _rotation_xyz_deg(angles: Sequence[float]) -> FloatArray:
    rx, ry, rz = (math.radians(a) for a in angles)
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    rotation: FloatArray = z @ y @ x
    return rotation


def pose(
    translation_m: Sequence[float], rotation_xyz_deg: Sequence[float] = (0, 0, 0)
) -> FloatArray:
    """A 4 × 4 model_from_object transform: rotation Rz·Ry·Rx (degrees), then translation."""
    out = np.eye(4)
    out[:3, :3] = _rotation_xyz_deg(rotation_xyz_deg)
    out[:3, 3] = np.asarray(translation_m, dtype=np.float64)
    return out


def read_object_path(path: Path) -> FloatArray:
    """An object's trajectory from CSV: N × 4 × 4 poses.

    Columns ``tx_mm, ty_mm, tz_mm`` and optionally ``rx_deg, ry_deg, rz_deg``
    (rotation Rz·Ry·Rx), one row per frame (or a single row for a still object).
    """
    try:
        with Path(path).open(newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise PhysemeError(f"cannot read object path {path}: {e}") from e
    if not rows:
        raise PhysemeError(f"{path}: the object path has no rows")
    needed = ("tx_mm", "ty_mm", "tz_mm")
    missing = [c for c in needed if c not in rows[0]]
    if missing:
        raise PhysemeError(
            f"{path}: missing columns {', '.join(missing)} (have {', '.join(rows[0])})"
        )
    poses = []
    for number, row in enumerate(rows, start=2):
        try:
            t = [float(row[c]) * 1e-3 for c in needed]
            r = [float(row.get(c) or 0.0) for c in ("rx_deg", "ry_deg", "rz_deg")]
        except ValueError as e:
            raise PhysemeError(f"{path}:{number}: {e}") from e
        poses.append(pose(t, r))
    return np.stack(poses)


def _forward_input(activations: FloatArray, jaw: FloatArray) -> tuple[FloatArray, FloatArray]:
    a = np.asarray(activations, dtype=np.float64)
    j = np.asarray(jaw, dtype=np.float64)
    if a.ndim != 2:
        raise PhysemeError(f"activations must be frames × muscles, got shape {a.shape}")
    if j.shape != (len(a), 3):
        raise PhysemeError(f"jaw must be {len(a)} × 3 (opening rad, slides m), got {j.shape}")
    # The worker holds each to its muscle's range ([0, 1], or [−t, 1 − t] for a
    # resting tone t) and names the muscle; no range is wider than [−1, 1].
    if not np.isfinite(a).all() or (a < -1).any() or (a > 1).any():
        raise PhysemeError("activations must be finite and in [-1, 1]")
    if not np.isfinite(j).all():
        raise PhysemeError("jaw must be finite")
    return a, j


def build_forward_request(
    activations: FloatArray,
    jaw: FloatArray,
    *,
    mode: ForwardMode = ForwardMode.QUASISTATIC,
    frame_rate_hz: float | None = None,
    dynamics: Dynamics | None = None,
    contact: Contact | None = None,
    objects: Sequence[RigidObject] = (),
    include_nodes: bool = False,
    first_frame: int = 0,
) -> pb.Forward:
    """A Forward request for F frames of activations (F × #muscles) and jaw (F × 3).

    Args:
        mode: time integration; the dynamic modes need ``frame_rate_hz``.
        frame_rate_hz: the capture (or synthesis) frame rate.
        dynamics: substeps and damping of the dynamic modes (defaults if None).
        contact: contact settings, or None for no contact (objects then still
            collide with the face, but the face not with itself or the teeth).
        objects: rigid objects; each has one pose or one per frame.
    """
    a, j = _forward_input(activations, jaw)
    mode = ForwardMode(mode)
    request = pb.Forward(
        frames=[
            pb.ForwardInput(activations=row.tolist(), jaw=jr.tolist())
            for row, jr in zip(a, j, strict=True)
        ],
        include_nodes=include_nodes,
        first_frame=first_frame,
        mode=_MODE_PB[mode],
    )
    if mode is not ForwardMode.QUASISTATIC:
        if frame_rate_hz is None or not (frame_rate_hz > 0 and math.isfinite(frame_rate_hz)):
            raise PhysemeError(f"mode {mode.value} needs a frame rate > 0 Hz, got {frame_rate_hz}")
        request.frame_interval_s = 1.0 / frame_rate_hz
        d = dynamics or Dynamics()
        request.substeps = d.substeps
        if d.rayleigh_mass_per_s is not None:
            request.dynamics.rayleigh_mass_per_s = d.rayleigh_mass_per_s
        if d.rayleigh_stiffness_s is not None:
            request.dynamics.rayleigh_stiffness_s = d.rayleigh_stiffness_s
        request.dynamics.default_density_kg_m3 = d.default_density_kg_m3
        request.dynamics.start_at_first_frame_equilibrium = d.start_at_first_frame_equilibrium
    if contact is not None:
        request.contact.CopyFrom(
            pb.ContactSettings(
                self_contact=contact.self_contact,
                teeth=contact.teeth,
                stiffness_pa_per_m2=contact.stiffness_pa_per_m2,
                max_depth_m=contact.max_depth_m,
                teeth_gap_m=contact.teeth_gap_m,
            )
        )
    for obj in objects:
        if len(obj.poses) not in (1, len(a)):
            raise PhysemeError(
                f"object {obj.name!r} has {len(obj.poses)} poses; 1 or one per frame ({len(a)}) needed"
            )
        if obj.triangles.max() >= len(obj.vertices_m):
            raise PhysemeError(
                f"object {obj.name!r}: a triangle refers to a vertex that does not exist"
            )
        request.objects.append(
            pb.RigidObject(
                name=obj.name,
                vertices=obj.vertices_m.ravel().tolist(),
                triangles=obj.triangles.ravel().tolist(),
                poses=obj.poses.reshape(-1).tolist(),
                attached_to=pb.RigidObject.JAW
                if obj.attached_to == "jaw"
                else pb.RigidObject.WORLD,
            )
        )
    return request


@dataclass
class ForwardResult:
    """The frames of one forward simulation, in frame order (F frames)."""

    markers_m: FloatArray  # F × #markers × 3
    skin_m: FloatArray  # F × #skin nodes × 3 (float32 from the worker)
    skin_nodes: IntArray  # node index of each skin row
    nodes_m: FloatArray | None  # F × #nodes × 3 with include_nodes
    status: list[str] = field(default_factory=list)
    iterations: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    factorizations: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    seconds: FloatArray = field(default_factory=lambda: np.zeros(0))
    factor_seconds: FloatArray = field(default_factory=lambda: np.zeros(0))
    kinetic_energy_j: FloatArray = field(default_factory=lambda: np.zeros(0))
    max_penetration_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    active_contacts: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    time_steps: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    failed_frames: int = 0
    total_seconds: float = 0.0


def run_forward(
    worker: WorkerProcess,
    request: pb.Forward,
    *,
    timeout_per_frame_s: float | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> ForwardResult:
    """Runs a Forward request (the worker must hold a model) and collects every frame."""
    frames: dict[int, pb.ForwardFrame] = {}
    done: pb.ForwardDone | None = None
    for reply in worker.stream(
        request, is_last=lambda r: r.HasField("forward_done"), timeout_per_reply=timeout_per_frame_s
    ):
        if reply.HasField("forward_done"):
            done = reply.forward_done
            break
        frame = reply.forward_frame
        frames[frame.frame - request.first_frame] = frame
        if on_frame is not None:
            on_frame(frame.frame)
    assert done is not None
    ordered = [frames[i] for i in range(len(frames))]

    def stack(attr: str, dtype: type, width: int = 3) -> FloatArray:
        return (
            np.stack(
                [
                    np.frombuffer(getattr(f, attr), dtype=dtype)
                    .reshape(-1, width)
                    .astype(np.float64)
                    for f in ordered
                ]
            )
            if ordered
            else np.zeros((0, 0, width))
        )

    return ForwardResult(
        markers_m=stack("marker_positions", np.float64),
        skin_m=stack("skin_positions", np.float32),
        skin_nodes=np.asarray(done.skin_nodes, dtype=np.int64),
        nodes_m=stack("node_positions", np.float64) if request.include_nodes else None,
        status=[f.summary.status for f in ordered],
        iterations=np.array([f.summary.iterations for f in ordered], dtype=np.int64),
        factorizations=np.array([f.summary.factorizations for f in ordered], dtype=np.int64),
        seconds=np.array([f.summary.seconds for f in ordered]),
        factor_seconds=np.array([f.factor_seconds for f in ordered]),
        kinetic_energy_j=np.array([f.kinetic_energy_j for f in ordered]),
        max_penetration_m=np.array([f.max_penetration_m for f in ordered]),
        active_contacts=np.array([f.active_contacts for f in ordered], dtype=np.int64),
        time_steps=np.array([f.time_steps for f in ordered], dtype=np.int64),
        failed_frames=int(done.failed_frames),
        total_seconds=float(done.seconds),
    )
