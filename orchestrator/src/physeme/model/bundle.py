"""Reading a model bundle (written by ``physeme-model build``) into numpy arrays.

The bundle is a directory with ``model.pb`` (a ``physeme.v1.ModelBundle``),
``skin.obj``/``skin.ply`` and ``manifest.json``; see
``workers/include/physeme/model/bundle.h``. Positions in the bundle are in
metres; this module keeps metres and says so in every name that matters.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from physeme.errors import PhysemeError
from physeme.v1 import model_pb2

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class BundleError(PhysemeError):
    """A model bundle that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class ModelBundle:
    """The arrays of a model bundle.

    Attributes:
        path: the bundle directory.
        nodes_m: N × 3 rest positions, metres.
        tets: T × 4 node indices.
        tet_muscle: T muscle index per tet, −1 for passive tissue.
        muscle_names: one per muscle, in the model's order (the activation order).
        rest_tones: per muscle, its resting tone in [0, 1) (0 for most and for every
            pressure actuator): activations are changes from the rest state, so
            muscle i's lies in [activation_lower[i], activation_upper[i]] =
            [−rest_tones[i], 1 − rest_tones[i]]
            (``workers/include/physeme/inverse/face_model.h``).
        skin_triangles: S × 3 node indices, outward.
        marker_names, marker_rigid: per marker.
        marker_triangles: M skin-triangle index per marker (into skin_triangles).
        marker_barycentric: M × 3; marker_offset_m: M normal offsets.
        fixed_nodes, jaw_nodes: node index arrays.
        sha256: of model.pb (the model's identity).
        proto: the raw message, for fields not unpacked here.
    """

    path: Path
    nodes_m: FloatArray
    tets: IntArray
    tet_muscle: IntArray
    muscle_names: list[str]
    rest_tones: FloatArray
    skin_triangles: IntArray
    marker_names: list[str]
    marker_rigid: npt.NDArray[np.bool_]
    marker_triangles: IntArray
    marker_barycentric: FloatArray
    marker_offset_m: FloatArray
    fixed_nodes: IntArray
    jaw_nodes: IntArray
    sha256: str
    proto: model_pb2.ModelBundle

    @property
    def activation_lower(self) -> FloatArray:
        """Per muscle, the lowest activation: −(resting tone), 0 without tone."""
        return np.zeros(len(self.rest_tones)) - self.rest_tones

    @property
    def activation_upper(self) -> FloatArray:
        """Per muscle, the highest activation: 1 − (resting tone)."""
        return 1.0 - self.rest_tones

    def marker_positions_m(self, nodes_m: FloatArray | None = None) -> FloatArray:
        """M × 3 marker positions (metres) on the skin of ``nodes_m`` (default: rest).

        Same formula as the worker: barycentric point of the skin triangle plus
        the offset along the triangle's unit normal.
        """
        x = self.nodes_m if nodes_m is None else nodes_m
        tri = x[self.skin_triangles[self.marker_triangles]]  # M × 3 × 3
        point = np.einsum("mk,mkc->mc", self.marker_barycentric, tri)
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        result: FloatArray = point + self.marker_offset_m[:, None] * normal
        return result


def read_bundle(path: Path) -> ModelBundle:
    """Reads a bundle directory (or its model.pb), checking the manifest's hash.

    Raises:
        BundleError: missing files, a hash mismatch, or an unparsable message.
    """
    directory = path if path.is_dir() else path.parent
    model_pb = directory / "model.pb"
    try:
        data = model_pb.read_bytes()
    except OSError as err:
        raise BundleError(f"{model_pb}: cannot read the model bundle ({err.strerror})") from err
    digest = hashlib.sha256(data).hexdigest()
    manifest_path = directory / "manifest.json"
    if manifest_path.exists():
        try:
            manifest = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise BundleError(f"{manifest_path}: not valid JSON ({err})") from err
        if manifest.get("model_pb_sha256") != digest:
            raise BundleError(f"{model_pb}: content does not match manifest.json's hash")
    message = model_pb2.ModelBundle()
    try:
        message.ParseFromString(data)
    except Exception as err:  # protobuf raises DecodeError or RuntimeWarning subclasses
        raise BundleError(f"{model_pb}: not a ModelBundle ({err})") from err
    return ModelBundle(
        path=directory,
        nodes_m=np.asarray(message.nodes, dtype=np.float64).reshape(-1, 3),
        tets=np.asarray(message.tets, dtype=np.int64).reshape(-1, 4),
        tet_muscle=np.asarray(message.tet_muscle, dtype=np.int64),
        muscle_names=[m.name for m in message.muscles],
        rest_tones=np.array([m.rest_tone for m in message.muscles], dtype=np.float64),
        skin_triangles=np.asarray(message.skin_triangles, dtype=np.int64).reshape(-1, 3),
        marker_names=[m.name for m in message.markers],
        marker_rigid=np.array([m.rigid for m in message.markers], dtype=bool),
        marker_triangles=np.array([m.triangle for m in message.markers], dtype=np.int64),
        marker_barycentric=np.array(
            [list(m.barycentric) for m in message.markers], dtype=np.float64
        ).reshape(-1, 3),
        marker_offset_m=np.array([m.offset_m for m in message.markers], dtype=np.float64),
        fixed_nodes=np.asarray(message.fixed_nodes, dtype=np.int64),
        jaw_nodes=np.asarray(message.jaw_nodes, dtype=np.int64),
        sha256=digest,
        proto=message,
    )


def muscle_tet_centroids_mm(bundle: ModelBundle) -> list[tuple[str, FloatArray]]:
    """(muscle name, K × 3 centroids in mm of its tets) for every muscle."""
    centroids = bundle.nodes_m[bundle.tets].mean(axis=1) * 1e3
    return [
        (name, centroids[bundle.tet_muscle == index])
        for index, name in enumerate(bundle.muscle_names)
    ]
