"""The ArtiSynth (Badin) face as a Physeme model: read the ANSYS files, write a bundle.

The source is the FEM face of one speaker from ArtiSynth's models (after
Nazari et al. 2010), as a directory holding

- ``face.node`` / ``face.elem``: ANSYS nodes (id, x, y, z in metres) and
  8-node elements (hexahedra; wedges repeat slot 3 in slot 4 and slot 7 in
  slot 8), ids 1-based;
- ``face_muscle_fibres.json`` + ``face_muscles_CH_with_LLS.node``: the
  left-side muscles as fibre polylines over the node file's point ids (the
  masseter's points are absent, so it is left out);
- ``face_jaw_attachments.txt``: 0-based node indices rigidly tied to the jaw;
  ``internal_face_nodes.nodenum``: the inner surface, and
  ``lip_/cheek_/nose_free_nodes.nodenum``: inner nodes left free,
  ``edge_nodes.nodenum``: the cut rim of the face (ANSYS ids);
- ``badinjaw.obj``: the mandible surface (for the jaw frame).

What the importer promises:

- **Frame.** The bundle is in Physeme's face frame (as the generated face):
  x to the subject's left, y up, z forward, metres. Badin's own frame has x
  backward (the face looks toward −x), y to the subject's right and z up, so
  a source point p maps to ``R p + t`` with ``R`` = :data:`MODEL_FROM_SOURCE`
  and ``t`` chosen so that the stomion lies at x = y = 0 and the midpoint of
  the condyles at z = 0 (:attr:`BadinFace.translation_m`). Node ``i`` of the
  bundle is ANSYS node ``i + 1`` in the original-element path.
- **Tets (path a, :func:`bundle_from_elements`).** Every quad face is cut
  along the diagonal through its smallest-index vertex, so neighbouring
  elements' splits agree (conforming, no new nodes), and every element is
  coned from its smallest-index vertex (a hexahedron gives 6 tets, a wedge 3).
  Some Badin elements are too distorted for that (a non-positive tet, or no
  positive tiling of those cuts at all): another tiling is searched for, and
  where none exists a few faces are re-cut along their other diagonal, with
  the neighbours that share them (56 quads of the Badin face). Every tet is
  positive; some are slivers, as the source elements are.
- **Node sets.** Jaw nodes: the jaw attachment list. Fixed nodes: the inner
  surface and the cut rim, less the free lip/cheek/nose sets and the jaw
  nodes (as ArtiSynth's BadinFaceDemo fixes them). The sets are disjoint.
- **Muscles.** 11 left muscles from the fibre file, mirrored across the
  mid-sagittal plane to 11 right ones (22 in all, ``<name>_l`` then
  ``<name>_r``), fibre points outside the flesh dropped. A tet belongs to the muscle whose fibre polylines pass
  nearest its centroid, if within ``radius_mm``; its fibre direction blends
  the tangents of that muscle's 3 nearest polyline segments (the rule of
  ``physeme-model build``).
- **Materials.** The generated face's fat and muscle Mooney–Rivlin sets.
- **Markers.** A jittered hexagonal layout (the generated face's spacing)
  cast onto the front-facing skin, away from the eyes, the nostrils, the
  mouth and the cut rim; forehead and nose-bridge markers are rigid.
- **Re-meshing (path b, :func:`write_spec`).** The same boundary (regions
  ``skin`` / ``bone_fixed`` / ``bone_jaw`` / ``cavity`` from the node sets),
  muscles, jaw, markers and
  landmarks as an anatomy spec, which ``physeme-model build SPEC OUT --tets N
  --quality Q`` meshes with TetGen at the chosen resolution
  (:func:`import_artisynth` does both). The source boundary folds through
  itself at the mouth corners; :func:`untangle_surface` moves the ~20
  vertices involved by < 0.4 mm first (TetGen refuses a self-intersecting
  surface). TetGen keeps the boundary's vertices (~4 mm apart) and its thin lips
  and eyelids need small tets, so the coarsest re-meshed face is ~43k tets at
  quality 3, ~60k at 2 and ~100k at the builder's 1.5.

Bad input (a missing file, a malformed line, an element that is neither a
hexahedron nor a wedge, a fibre point that is absent) raises
:class:`ArtisynthError` naming the file and the line.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

import physeme
from physeme.errors import PhysemeError
from physeme.model.generate import MARKER_SPACING_MM
from physeme.model.spec import REGIONS, AnatomySpec, Jaw, Marker, Material, Muscle
from physeme.model.spec import write_spec as write_anatomy_spec
from physeme.v1 import model_pb2

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class ArtisynthError(PhysemeError):
    """ArtiSynth source files that cannot be imported; the message says which and why."""


#: Badin frame → Physeme face frame: x_model = −y, y_model = z, z_model = −x.
MODEL_FROM_SOURCE: FloatArray = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])

#: The generated face's materials (physeme.model.generate), by name.
MATERIALS: dict[str, Material] = {
    "fat": Material(mu10_pa=2500.0, mu01_pa=1175.0, kappa_pa=25000.0, density_kg_m3=1040.0),
    "muscle": Material(mu10_pa=3000.0, mu01_pa=1175.0, kappa_pa=30000.0, density_kg_m3=1040.0),
}
#: Peak isometric fibre stress of every muscle, Pa (the spec's default).
SIGMA_MAX_PA = 3.0e5
#: Tube radius around the fibres, mm; ArtiSynth's BadinFemMuscleFaceDemo selects
#: the elements within 6 mm of each fibre.
DEFAULT_RADIUS_MM = 6.0
#: TetGen radius-edge bound of the re-meshed face. The Badin boundary keeps its
#: ~4 mm vertex spacing and thin lips and eyelids, so the builder's 1.5 cannot go
#: below ~100k tets (6.7 % of them above the bound); 3 gives ~43k at the
#: coarsest, 2 ~60k (``--tets 30000``, with the builder's facet merging).
DEFAULT_REMESH_QUALITY = 3.0

#: Source abbreviation → muscle name in the bundle (before the _l / _r suffix).
MUSCLE_NAMES: dict[str, str] = {
    "DAO": "depressor_anguli_oris",
    "BUC": "buccinator",
    "DLI": "depressor_labii_inferioris",
    "MENT": "mentalis",
    "MAS": "masseter",
    "OOM": "orbicularis_oris_marginal",
    "OOP": "orbicularis_oris_peripheral",
    "LLSAN": "levator_labii_superioris_alaeque_nasi",
    "LAO": "levator_anguli_oris",
    "RIS": "risorius",
    "ZYG": "zygomaticus_major",
    "LLS": "levator_labii_superioris",
}

NODE_FILE = "face.node"
ELEMENT_FILE = "face.elem"
FIBRE_FILE = "face_muscle_fibres.json"
FIBRE_POINT_FILE = "face_muscles_CH_with_LLS.node"
JAW_FILE = "face_jaw_attachments.txt"
INNER_FILE = "internal_face_nodes.nodenum"
RIM_FILE = "edge_nodes.nodenum"
FREE_FILES = ("lip_free_nodes.nodenum", "cheek_free_nodes.nodenum", "nose_free_nodes.nodenum")
MANDIBLE_FILE = "badinjaw.obj"

# Hexahedron faces in ANSYS slot order (I J K L bottom, M N O P top), outward
# for a positively oriented element; wedges collapse slot 3 = 2 and 7 = 6.
_HEX_FACES = ((0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
# Tet faces, outward for a positive tet (as the C++ builder).
_TET_FACES = ((1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1))
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[EeDd][+-]?\d+)?")


# --- reading the source ------------------------------------------------------------


@dataclass(frozen=True)
class SourceMuscle:
    """One left-side muscle of the source: its fibres in the source frame (metres)."""

    abbreviation: str
    name: str
    fibres_m: list[FloatArray]


@dataclass(frozen=True)
class BadinSource:
    """The ArtiSynth files, parsed, in the source frame and numbering (0-based).

    Attributes:
        nodes_m: N × 3 node positions, metres (row i = ANSYS node i + 1).
        elements: E × 8 node indices in ANSYS slot order.
        wedge: E bool, True where the element is a wedge.
        muscles: the usable left-side muscles, in the fibre file's order.
        skipped_muscles: abbreviations listed without their points (the masseter).
        jaw_nodes, inner_nodes, free_nodes, rim_nodes: sorted node indices.
        mandible_m: V × 3 vertices of the mandible surface, metres.
        files: the files read, in order (their SHA-256 identifies the import).
    """

    nodes_m: FloatArray
    elements: IntArray
    wedge: npt.NDArray[np.bool_]
    muscles: list[SourceMuscle]
    skipped_muscles: list[str]
    jaw_nodes: IntArray
    inner_nodes: IntArray
    free_nodes: IntArray
    rim_nodes: IntArray
    mandible_m: FloatArray
    files: list[Path] = field(default_factory=list)

    def sha256(self) -> str:
        """SHA-256 over each file's name and bytes, in the order read."""
        digest = hashlib.sha256()
        for path in self.files:
            digest.update(path.name.encode())
            digest.update(path.read_bytes())
        return digest.hexdigest()


def _lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines()
    except FileNotFoundError as err:
        raise ArtisynthError(
            f"{path}: missing (an ArtiSynth Badin face directory needs it)"
        ) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ArtisynthError(f"{path}: cannot read ({err})") from err


def read_ansys_nodes(path: Path) -> tuple[IntArray, FloatArray]:
    """(ids, K × 3 positions) of an ANSYS node file (``id x y z``; adjacent signed
    fixed-width fields such as ``0.57E-01-0.40E-02`` are split)."""
    ids: list[int] = []
    points: list[list[float]] = []
    for number, line in enumerate(_lines(path), start=1):
        if not line.strip():
            continue
        tokens = _NUMBER.findall(line)
        if len(tokens) != 4:
            raise ArtisynthError(f"{path}:{number}: expected 'id x y z', got {line.strip()!r}")
        try:
            ids.append(int(tokens[0]))
        except ValueError as err:
            raise ArtisynthError(
                f"{path}:{number}: node id {tokens[0]!r} is not an integer"
            ) from err
        points.append([float(t.replace("D", "E").replace("d", "e")) for t in tokens[1:]])
    if not ids:
        raise ArtisynthError(f"{path}: no nodes")
    id_array = np.array(ids, dtype=np.int64)
    if len(np.unique(id_array)) != len(id_array):
        raise ArtisynthError(f"{path}: duplicate node ids")
    return id_array, np.array(points, dtype=np.float64)


def read_ansys_elements(path: Path, num_nodes: int) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """(E × 8 zero-based node indices, E wedge flags) of an ANSYS element file whose
    lines are 8 node ids (1-based, consecutive ids from 1) and attributes."""
    elements: list[list[int]] = []
    wedge: list[bool] = []
    for number, line in enumerate(_lines(path), start=1):
        if not line.strip():
            continue
        try:
            values = [int(v) for v in line.split()]
        except ValueError as err:
            raise ArtisynthError(f"{path}:{number}: expected integers ({err})") from err
        if len(values) < 8:
            raise ArtisynthError(f"{path}:{number}: expected 8 node ids, got {len(values)} values")
        slots = values[:8]
        if min(slots) < 1 or max(slots) > num_nodes:
            raise ArtisynthError(f"{path}:{number}: node id out of range 1..{num_nodes} in {slots}")
        unique = len(set(slots))
        if unique == 8:
            wedge.append(False)
        elif unique == 6 and slots[2] == slots[3] and slots[6] == slots[7]:
            wedge.append(True)
        else:
            raise ArtisynthError(
                f"{path}:{number}: element {slots} is neither a hexahedron (8 distinct ids) nor "
                "a wedge (slot 4 = slot 3, slot 8 = slot 7)"
            )
        elements.append([s - 1 for s in slots])
    if not elements:
        raise ArtisynthError(f"{path}: no elements")
    return np.array(elements, dtype=np.int64), np.array(wedge, dtype=bool)


def _read_ints(path: Path) -> IntArray:
    values: list[int] = []
    for number, line in enumerate(_lines(path), start=1):
        for token in line.split():
            try:
                values.append(int(token))
            except ValueError as err:
                raise ArtisynthError(f"{path}:{number}: {token!r} is not a node number") from err
    return np.array(values, dtype=np.int64)


def _node_set(path: Path, num_nodes: int, one_based: bool) -> IntArray:
    values = _read_ints(path) - (1 if one_based else 0)
    bad = values[(values < 0) | (values >= num_nodes)]
    if len(bad):
        shown = int(bad[0]) + (1 if one_based else 0)
        raise ArtisynthError(f"{path}: node {shown} is not in the mesh ({num_nodes} nodes)")
    return np.unique(values)


def read_obj_vertices(path: Path) -> FloatArray:
    """The ``v`` lines of an OBJ file, K × 3."""
    vertices = [
        [float(v) for v in line.split()[1:4]] for line in _lines(path) if line.startswith("v ")
    ]
    if not vertices:
        raise ArtisynthError(f"{path}: no vertices")
    return np.array(vertices, dtype=np.float64)


def read_badin(directory: Path) -> BadinSource:
    """Parses the ArtiSynth Badin face directory (see the module docstring).

    Raises:
        ArtisynthError: a missing or malformed file.
    """
    if not directory.is_dir():
        raise ArtisynthError(f"{directory}: not a directory")
    files: list[Path] = []

    def path(name: str) -> Path:
        files.append(directory / name)
        return directory / name

    ids, nodes = read_ansys_nodes(path(NODE_FILE))
    if not np.array_equal(ids, np.arange(1, len(ids) + 1)):
        raise ArtisynthError(f"{directory / NODE_FILE}: node ids must be 1, 2, ... in order")
    elements, wedge = read_ansys_elements(path(ELEMENT_FILE), len(nodes))

    fibre_path = path(FIBRE_FILE)
    try:
        listing = json.loads(fibre_path.read_text())
        entries = listing["muscles"]
    except FileNotFoundError as err:
        raise ArtisynthError(f"{fibre_path}: missing") from err
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ArtisynthError(f"{fibre_path}: not a fibre listing ({err})") from err
    point_ids, points = read_ansys_nodes(path(FIBRE_POINT_FILE))
    lookup = {int(i): points[k] for k, i in enumerate(point_ids)}
    muscles: list[SourceMuscle] = []
    skipped: list[str] = []
    for index, entry in enumerate(entries):
        try:
            abbreviation = str(entry["abbreviation"])
            fibres = [[int(p) for p in fibre] for fibre in entry["fibres"]]
        except (KeyError, TypeError, ValueError) as err:
            raise ArtisynthError(f"{fibre_path}: muscles[{index}]: malformed ({err})") from err
        missing = [p for fibre in fibres for p in fibre if p not in lookup]
        if len(missing) == sum(len(f) for f in fibres):
            skipped.append(abbreviation)  # no points at all: the masseter
            continue
        if missing:
            raise ArtisynthError(
                f"{fibre_path}: muscles[{index}] ({abbreviation}): point {missing[0]} is not in "
                f"{FIBRE_POINT_FILE}"
            )
        if abbreviation not in MUSCLE_NAMES:
            raise ArtisynthError(f"{fibre_path}: muscles[{index}]: unknown muscle {abbreviation!r}")
        polylines = [np.array([lookup[p] for p in fibre]) for fibre in fibres if len(fibre) >= 2]
        if not polylines:
            raise ArtisynthError(f"{fibre_path}: muscles[{index}] ({abbreviation}): no fibre")
        if any((f[:, 1] > 1e-6).any() for f in polylines):
            raise ArtisynthError(
                f"{fibre_path}: muscles[{index}] ({abbreviation}): a fibre point has y > 0 "
                "(the listing must be the left side, y ≤ 0)"
            )
        muscles.append(SourceMuscle(abbreviation, MUSCLE_NAMES[abbreviation], polylines))

    num_nodes = len(nodes)
    jaw = _node_set(path(JAW_FILE), num_nodes, one_based=False)
    inner = _node_set(path(INNER_FILE), num_nodes, one_based=True)
    free = np.unique(
        np.concatenate([_node_set(path(name), num_nodes, one_based=True) for name in FREE_FILES])
    )
    rim = _node_set(path(RIM_FILE), num_nodes, one_based=True)
    mandible = read_obj_vertices(path(MANDIBLE_FILE))
    return BadinSource(
        nodes_m=nodes,
        elements=elements,
        wedge=wedge,
        muscles=muscles,
        skipped_muscles=skipped,
        jaw_nodes=jaw,
        inner_nodes=inner,
        free_nodes=free,
        rim_nodes=rim,
        mandible_m=mandible,
        files=files,
    )


# --- tets and surfaces -------------------------------------------------------------


def orient(x: FloatArray, tets: IntArray) -> FloatArray:
    """6 × signed volume of each tet: (x1 − x0) × (x2 − x0) · (x3 − x0)."""
    a, b, c, d = (x[tets[:, k]] for k in range(4))
    result: FloatArray = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)
    return result


def _polygons(slots: Sequence[int]) -> list[list[int]]:
    """The element's outward faces (triangles and quads) as node lists."""
    out: list[list[int]] = []
    for face in _HEX_FACES:
        polygon: list[int] = []
        for slot in face:
            if slots[slot] not in polygon:
                polygon.append(slots[slot])
        if len(polygon) >= 3:
            out.append(polygon)
    return out


Cuts = dict[tuple[int, ...], tuple[int, int]]


def _default_cut(polygon: Sequence[int]) -> tuple[int, int]:
    """The diagonal through the quad's smallest-index vertex."""
    k = polygon.index(min(polygon))
    a, b = polygon[k], polygon[(k + 2) % 4]
    return (a, b) if a < b else (b, a)


def _triangles(slots: Sequence[int], cuts: Cuts) -> list[tuple[int, int, int]]:
    """The element's outward boundary triangles; quads cut along ``cuts`` (keyed by
    the sorted quad), else along the diagonal through their smallest-index vertex."""
    out: list[tuple[int, int, int]] = []
    for polygon in _polygons(slots):
        if len(polygon) == 3:
            out.append((polygon[0], polygon[1], polygon[2]))
            continue
        diagonal = cuts.get(tuple(sorted(polygon)), _default_cut(polygon))
        k = polygon.index(diagonal[0])
        p = polygon[k:] + polygon[:k]
        out += [(p[0], p[1], p[2]), (p[0], p[2], p[3])]
    return out


def _tet_orient(x: Sequence[Sequence[float]], a: int, b: int, c: int, d: int) -> float:
    """(x_b − x_a) × (x_c − x_a) · (x_d − x_a), in plain floats (called very often)."""
    ax, ay, az = x[a]
    ux, uy, uz = x[b][0] - ax, x[b][1] - ay, x[b][2] - az
    vx, vy, vz = x[c][0] - ax, x[c][1] - ay, x[c][2] - az
    wx, wy, wz = x[d][0] - ax, x[d][1] - ay, x[d][2] - az
    return float((uy * vz - uz * vy) * wx + (uz * vx - ux * vz) * wy + (ux * vy - uy * vx) * wz)


def _canonical(face: tuple[int, int, int]) -> tuple[int, int, int]:
    k = face.index(min(face))
    return (face[k], face[(k + 1) % 3], face[(k + 2) % 3])


def _tiling(
    x: Sequence[Sequence[float]], slots: Sequence[int], cuts: Cuts
) -> list[tuple[int, int, int, int]] | None:
    """Positive tets without new nodes that fill the element and match its cut
    faces, or None if there are none.

    First the cone from the smallest-index vertex v over the triangles not
    containing v (valid when every face through v is cut through v); otherwise, or
    if a cone tet is not positive, an advancing-front search over all tilings
    (each open face, with the unfilled region behind it, gets a tet towards one of
    the element's vertices; faces met from both sides close) keeps the one whose
    smallest tet is largest.
    """
    triangles = _triangles(slots, cuts)
    apex = min(slots)
    through_apex = all(
        apex in t
        for polygon in _polygons(slots)
        if apex in polygon
        for t in triangles
        if set(t) <= set(polygon)
    )
    if through_apex:
        # Each triangle (a, b, c) is outward, so the apex lies behind it.
        cone = [(a, c, b, apex) for a, b, c in triangles if apex not in (a, b, c)]
        if min(_tet_orient(x, *t) for t in cone) > 0:
            return cone
    vertices = sorted(set(slots))
    best: list[tuple[float, list[tuple[int, int, int, int]]]] = []

    def search(
        front: frozenset[tuple[int, int, int]],
        tets: list[tuple[int, int, int, int]],
        smallest: float,
    ) -> None:
        if not front:
            if not best or smallest > best[0][0]:
                best[:] = [(smallest, list(tets))]
            return
        if len(tets) >= 6 or (best and smallest <= best[0][0]):
            return
        a, b, c = min(front)
        candidates = [(_tet_orient(x, a, c, b, d), d) for d in vertices if d not in (a, b, c)]
        for volume, d in sorted(candidates, reverse=True):  # the best first: prunes more
            if volume <= 0 or (best and volume <= best[0][0]):
                break
            tet = (a, c, b, d)
            opened = set(front)
            opened.discard((a, b, c))
            ok = True
            for f in _TET_FACES[:3]:
                outward = _canonical((tet[f[0]], tet[f[1]], tet[f[2]]))
                if outward in opened:
                    opened.discard(outward)
                    continue
                inward = _canonical((outward[0], outward[2], outward[1]))
                if inward in opened:
                    ok = False
                    break
                opened.add(inward)
            if ok:
                search(frozenset(opened), [*tets, tet], min(smallest, volume))

    search(frozenset(_canonical(t) for t in triangles), [], math.inf)
    return best[0][1] if best else None


def _quad_of(
    key: tuple[int, ...], owners: dict[tuple[int, ...], list[int]], elements: list[list[int]]
) -> list[int]:
    for polygon in _polygons(elements[owners[key][0]]):
        if tuple(sorted(polygon)) == key:
            return polygon
    raise AssertionError(key)


def split_elements(elements: IntArray, x: FloatArray) -> tuple[IntArray, IntArray, int]:
    """Conforming tets of hexahedra and wedges (ANSYS slot order), no new nodes.

    Every quad face is cut along the diagonal through its smallest-index vertex,
    so a face shared by two elements is cut the same way in both, and each element
    is coned from its smallest-index vertex (a hexahedron gives 6 tets, a wedge 3).
    A strongly non-convex element may have no positive tiling with those cuts;
    then the fewest of its faces are re-cut along their other diagonal such that
    it and the neighbours sharing those faces all tile positively (each element
    then keeps the tiling whose smallest tet is largest).

    Args:
        elements: E × 8 node indices; x: N × 3 node positions.
    Returns:
        (T × 4 positive tets, T index of the source element of each tet, the number
        of faces re-cut).
    Raises:
        ArtisynthError: an element that no choice of face cuts tiles positively.
    """
    element_list = elements.tolist()
    points = x.tolist()  # plain floats: _tet_orient runs ~10⁶ times
    owners: dict[tuple[int, ...], list[int]] = {}
    for e, slots in enumerate(element_list):
        for polygon in _polygons(slots):
            if len(polygon) == 4:
                owners.setdefault(tuple(sorted(polygon)), []).append(e)
    memo: dict[tuple[int, tuple[tuple[int, int], ...]], list[tuple[int, int, int, int]] | None] = {}

    def tile(e: int, cuts: Cuts) -> list[tuple[int, int, int, int]] | None:
        slots = element_list[e]
        key = (
            e,
            tuple(cuts.get(tuple(sorted(p)), (-1, -1)) for p in _polygons(slots) if len(p) == 4),
        )
        if key not in memo:
            memo[key] = _tiling(points, slots, cuts)
        return memo[key]

    cuts: Cuts = {}
    tilings = [tile(e, cuts) for e in range(len(element_list))]
    # Min-conflicts repair: re-cut faces of an untileable element so that it tiles,
    # breaking as few neighbours as possible (a broken neighbour is repaired in
    # turn); a face just re-cut is not re-cut back at once (tabu).
    failing = sorted(e for e, t in enumerate(tilings) if t is None)
    recent: list[tuple[int, ...]] = []
    steps = 0
    while failing:
        steps += 1
        e = failing[0]
        if steps > 200 + 50 * len(element_list) // 1000:
            raise ArtisynthError(
                f"element {e + 1} (nodes {[s + 1 for s in element_list[e]]}) cannot be split "
                "into positive tets with any cut of its faces: inverted or degenerate element"
            )
        quads = [p for p in _polygons(element_list[e]) if len(p) == 4]
        keys = [tuple(sorted(p)) for p in quads]
        best_option = None
        for allow_tabu in (False, True):
            for flips in range(1, 1 << len(quads)):
                flipped = [k for q, k in enumerate(keys) if flips >> q & 1]
                if not allow_tabu and any(k in recent for k in flipped):
                    continue
                trial = dict(cuts)
                for k, polygon in zip(keys, quads, strict=True):
                    if k in flipped:
                        now = cuts.get(k, _default_cut(polygon))
                        other = tuple(sorted(set(polygon) - set(now)))
                        trial[k] = (other[0], other[1])
                affected = {n for k in flipped for n in owners[k]} | {e}
                new = {n: tile(n, trial) for n in sorted(affected)}
                if new[e] is None:
                    continue
                score = (sum(t is None for t in new.values()), len(flipped), flips)
                if best_option is None or score < best_option[0]:
                    best_option = (score, flipped, trial, new)
            if best_option is not None:
                break
        if best_option is None:
            raise ArtisynthError(
                f"element {e + 1} (nodes {[s + 1 for s in element_list[e]]}) cannot be split "
                "into positive tets with any cut of its faces: inverted or degenerate element"
            )
        _, flipped, cuts, new = best_option
        recent = (recent + flipped)[-8:]
        for n, tiling in new.items():
            tilings[n] = tiling
        failing = sorted(
            set(failing) - {n for n, t in new.items() if t is not None}
            | {n for n, t in new.items() if t is None}
        )
    recut = sum(
        1 for k, cut in cuts.items() if cut != _default_cut(_quad_of(k, owners, element_list))
    )
    tets: list[tuple[int, int, int, int]] = []
    source: list[int] = []
    for e, tiling in enumerate(tilings):
        assert tiling is not None
        tets += tiling
        source += [e] * len(tiling)
    return np.array(tets, dtype=np.int64), np.array(source, dtype=np.int64), recut


def boundary_triangles(tets: IntArray) -> IntArray:
    """The faces used by exactly one tet, outward (counter-clockwise seen from outside)."""
    faces = np.concatenate([tets[:, list(f)] for f in _TET_FACES])
    keys = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    boundary: IntArray = faces[counts[inverse.ravel()] == 1]
    return boundary


def _boundary_loops(triangles: IntArray) -> list[IntArray]:
    """Node sets of the connected chains of edges used by one triangle only."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    keys = np.sort(edges, axis=1)
    unique, counts = np.unique(keys, axis=0, return_counts=True)
    open_edges = unique[counts == 1]
    parent: dict[int, int] = {}

    def find(a: int) -> int:
        while parent.setdefault(a, a) != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in open_edges.tolist():
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for node in parent:
        groups.setdefault(find(node), []).append(node)
    return [np.array(sorted(g), dtype=np.int64) for g in groups.values()]


# --- the face in the model frame ---------------------------------------------------


@dataclass(frozen=True)
class BadinMuscle:
    """One muscle of the model: name, side and fibres in the model frame (mm)."""

    name: str
    side: str  # "left" or "right"
    fibres_mm: list[FloatArray]


@dataclass(frozen=True)
class BadinFace:
    """The source face split into tets and placed in Physeme's face frame.

    Attributes:
        nodes_m: N × 3, metres, model frame (row i = ANSYS node i + 1).
        tets: T × 4 positive tets; tet_element: T source element of each.
        triangles: B × 3 boundary triangles, outward; regions: B indices into
            :data:`physeme.model.spec.REGIONS`.
        fixed_nodes, jaw_nodes: sorted, disjoint node indices.
        muscles: 22 muscles, left then right of each.
        jaw: the mandible's frame (mm, as in the anatomy spec).
        markers: the skin markers (mm).
        landmarks: named points on the skin (mm).
        landmark_nodes: the node at each landmark that is a mesh node (lip corners
            and lip midpoints on the mouth opening).
        translation_m: t of x_model = MODEL_FROM_SOURCE · x_source + t.
        source: the parsed files.
        faces_recut: quads cut along their other diagonal to split every element
            into positive tets (see :func:`split_elements`).
    """

    nodes_m: FloatArray
    tets: IntArray
    tet_element: IntArray
    triangles: IntArray
    regions: IntArray
    fixed_nodes: IntArray
    jaw_nodes: IntArray
    muscles: list[BadinMuscle]
    jaw: Jaw
    markers: list[Marker]
    landmarks: dict[str, tuple[float, float, float]]
    landmark_nodes: dict[str, int]
    translation_m: FloatArray
    source: BadinSource
    faces_recut: int

    @property
    def skin_triangles(self) -> IntArray:
        result: IntArray = self.triangles[self.regions == REGIONS.index("skin")]
        return result


def _region_labels(
    triangles: IntArray, fixed: IntArray, jaw: IntArray, inner: IntArray, num_nodes: int
) -> IntArray:
    """skin unless every corner is on the inner surface or rim: then bone_fixed if all
    corners are fixed, bone_jaw if all are jaw nodes, else cavity (free inner surface)."""

    def mask(nodes: IntArray) -> npt.NDArray[np.bool_]:
        m = np.zeros(num_nodes, dtype=bool)
        m[nodes] = True
        return m

    is_fixed, is_jaw, is_inner = mask(fixed), mask(jaw), mask(inner)
    regions = np.full(len(triangles), REGIONS.index("skin"), dtype=np.int64)
    regions[is_inner[triangles].all(axis=1)] = REGIONS.index("cavity")
    regions[is_fixed[triangles].all(axis=1)] = REGIONS.index("bone_fixed")
    regions[is_jaw[triangles].all(axis=1)] = REGIONS.index("bone_jaw")
    return regions


def _condyles(mandible_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(left, right) condyle centres of the mandible (model frame, mm): on each side,
    the mean of the posterior vertices within 6 mm below the highest one."""
    out = []
    for sign in (1.0, -1.0):
        side = mandible_mm[sign * mandible_mm[:, 0] > 15.0]
        if len(side) == 0:
            raise ArtisynthError(
                f"{MANDIBLE_FILE}: no vertices on one side of the mid-sagittal plane"
            )
        posterior = side[side[:, 2] < side[:, 2].min() + 20.0]
        top = posterior[:, 1].max()
        out.append(posterior[posterior[:, 1] > top - 6.0].mean(axis=0))
    return out[0], out[1]


def _segments(fibres: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    starts = np.concatenate([f[:-1] for f in fibres])
    ends = np.concatenate([f[1:] for f in fibres])
    lengths = np.linalg.norm(ends - starts, axis=1)
    keep = lengths > 1e-9
    return starts[keep], (ends - starts)[keep] / lengths[keep, None], lengths[keep]


def assign_muscles(
    centroids_mm: FloatArray, muscles: Sequence[BadinMuscle], radius_mm: float
) -> tuple[IntArray, FloatArray]:
    """Per-tet muscle (or −1) and unit fibre direction, as ``physeme-model build`` does.

    A tet belongs to the muscle whose polylines pass nearest its centroid if that
    distance is ≤ ``radius_mm``; its direction blends the tangents of the muscle's 3
    nearest segments (sign-aligned with the nearest, weights 1 / (d + 0.01 mm)²).

    Args:
        centroids_mm: T × 3 tet centroids, mm.
    Returns:
        (T int muscle index or −1, T × 3 unit fibre for muscle tets, 0 elsewhere).
    """
    count = len(centroids_mm)
    best = np.full(count, np.inf)
    muscle = np.full(count, -1, dtype=np.int64)
    fibre = np.zeros((count, 3))
    for m, item in enumerate(muscles):
        a, tangent, length = _segments(item.fibres_mm)
        lo = np.min(np.concatenate(item.fibres_mm), axis=0) - radius_mm
        hi = np.max(np.concatenate(item.fibres_mm), axis=0) + radius_mm
        near = np.where(((centroids_mm >= lo) & (centroids_mm <= hi)).all(axis=1))[0]
        if len(near) == 0:
            continue
        p = centroids_mm[near]
        rel = p[:, None, :] - a[None, :, :]  # K × S × 3
        t = np.clip(np.einsum("ksc,sc->ks", rel, tangent), 0.0, length[None, :])
        distance = np.linalg.norm(rel - t[..., None] * tangent[None], axis=2)
        nearest = distance.min(axis=1)
        member = (nearest <= radius_mm) & (nearest < best[near])
        chosen = near[member]
        best[chosen] = nearest[member]
        muscle[chosen] = m
        order = np.argsort(distance[member], axis=1)[:, :3]
        d = np.take_along_axis(distance[member], order, axis=1)
        tangents = tangent[order]  # K × 3 × 3
        signs = np.sign(np.einsum("kjc,kc->kj", tangents, tangents[:, 0]))
        signs[signs == 0] = 1.0
        blended = np.einsum("kj,kjc->kc", signs / (d + 1e-2) ** 2, tangents)
        fibre[chosen] = blended / np.linalg.norm(blended, axis=1, keepdims=True)
    return muscle, fibre


def _ray_cast_front(
    points_xy: FloatArray, x: FloatArray, triangles: IntArray
) -> tuple[IntArray, FloatArray, FloatArray]:
    """For rays along −z from each (x, y): the front-most boundary triangle hit.

    Returns:
        (P triangle index or −1, P × 3 barycentric, P hit z), all in ``x``'s units.
    """
    tri = x[triangles]
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-12
    hit = np.full(len(points_xy), -1, dtype=np.int64)
    bary = np.zeros((len(points_xy), 3))
    depth = np.full(len(points_xy), -np.inf)
    for i, p in enumerate(points_xy):
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (
                (p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])
            ) / det
            v = (
                (b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])
            ) / det
        w = 1.0 - u - v
        inside = ok & (u >= 0) & (v >= 0) & (w >= 0)
        if not inside.any():
            continue
        z = w * tri[:, 0, 2] + u * tri[:, 1, 2] + v * tri[:, 2, 2]
        z = np.where(inside, z, -np.inf)
        k = int(np.argmax(z))
        hit[i], depth[i] = k, z[k]
        bary[i] = (w[k], u[k], v[k])
    return hit, bary, depth


def _place_markers(
    x_mm: FloatArray,
    triangles: IntArray,
    regions: IntArray,
    avoid: list[tuple[IntArray, float]],
    nasion_y: float,
    seed: int,
) -> list[Marker]:
    """A jittered hexagonal layout (MARKER_SPACING_MM apart) cast onto the skin seen
    from the front, keeping the points whose front-most hit is skin facing the viewer
    and farther than the given distance from each node group in ``avoid``."""
    rng = np.random.default_rng(seed)
    skin = regions == REGIONS.index("skin")
    skin_nodes = np.unique(triangles[skin])
    lo, hi = x_mm[skin_nodes, :2].min(axis=0), x_mm[skin_nodes, :2].max(axis=0)
    candidates = []
    row = 0
    y = lo[1] + 4.0
    while y < hi[1] - 4.0:
        shift = 0.5 * MARKER_SPACING_MM if row % 2 else 0.0
        xs = np.arange(lo[0] + 4.0 + shift, hi[0] - 4.0, MARKER_SPACING_MM)
        for px in xs:
            jx, jy = rng.uniform(-0.8, 0.8, size=2)
            candidates.append((px + jx, y + jy))
        y += MARKER_SPACING_MM * math.sqrt(3) / 2
        row += 1
    points = np.array(candidates)
    hit, bary, _ = _ray_cast_front(points, x_mm, triangles)
    tri = x_mm[triangles]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    markers: list[Marker] = []
    for p, k, w in zip(points, hit, bary, strict=True):
        if k < 0 or not skin[k] or normal[k, 2] < 0.35:
            continue
        position = w @ tri[k]
        if any(
            np.min(np.linalg.norm(x_mm[nodes] - position, axis=1)) < gap for nodes, gap in avoid
        ):
            continue
        rigid = bool(
            position[1] > nasion_y + 12.0
            or (abs(position[0]) < 7.0 and position[1] > nasion_y - 10.0)
        )
        markers.append(
            Marker(
                name=f"m{len(markers) + 1:03d}",
                position=(float(position[0]), float(position[1]), float(position[2])),
                rigid=rigid,
            )
        )
    return markers


def load_face(directory: Path, radius_mm: float = DEFAULT_RADIUS_MM, seed: int = 0) -> BadinFace:
    """Reads the Badin directory and prepares everything both import paths write.

    Args:
        directory: the ArtiSynth Badin face files (see the module docstring).
        radius_mm: tube radius around the fibres that makes a tet a muscle tet.
        seed: seed of the marker layout's jitter.

    Raises:
        ArtisynthError: bad source files, or a mesh the importer cannot use (a
            non-positive tet, a muscle without tets, no mouth opening).
    """
    if not radius_mm > 0:
        raise ArtisynthError(f"muscle radius must be > 0 mm (got {radius_mm})")
    source = read_badin(directory)
    rotated = source.nodes_m @ MODEL_FROM_SOURCE.T
    tets, tet_element, recut = split_elements(source.elements, rotated)
    volumes = orient(rotated, tets)
    if not (volumes > 0).all():
        bad = int(np.argmin(volumes))
        raise ArtisynthError(
            f"{directory / ELEMENT_FILE}: element {int(tet_element[bad]) + 1} splits into a tet "
            f"of non-positive volume ({volumes[bad] / 6:.3g} m³): inverted or degenerate element"
        )
    num_nodes = len(rotated)
    jaw = source.jaw_nodes
    inner_or_rim = np.union1d(source.inner_nodes, source.rim_nodes)
    fixed = np.setdiff1d(np.setdiff1d(inner_or_rim, source.free_nodes), jaw)
    triangles = boundary_triangles(tets)
    regions = _region_labels(triangles, fixed, jaw, inner_or_rim, num_nodes)

    # The mouth opening: the skin's open boundary loop that crosses the mid-sagittal
    # plane and is not the cut rim (the smaller of the two).
    skin = triangles[regions == REGIONS.index("skin")]
    loops = _boundary_loops(skin)
    midline = np.abs(rotated[:, 0]) < 1e-7
    crossing = [loop for loop in loops if midline[loop].any()]
    if len(crossing) < 2:
        raise ArtisynthError(f"{directory}: no mouth opening found in the skin surface")
    mouth = min(crossing, key=lambda loop: float(np.ptp(rotated[loop], axis=0).sum()))
    others = [loop for loop in loops if loop is not mouth]
    mid = mouth[midline[mouth]]
    upper, lower = mid[np.argmax(rotated[mid, 1])], mid[np.argmin(rotated[mid, 1])]
    left, right = mouth[np.argmax(rotated[mouth, 0])], mouth[np.argmin(rotated[mouth, 0])]
    stomion = 0.5 * (rotated[upper] + rotated[lower])

    mandible = source.mandible_m @ MODEL_FROM_SOURCE.T
    condyle_l, condyle_r = _condyles(mandible * 1e3)
    tmj_z = 0.5 * (condyle_l[2] + condyle_r[2]) * 1e-3
    translation = np.array([0.0, -stomion[1], -tmj_z])
    nodes_m = rotated + translation
    x_mm = nodes_m * 1e3
    condyle_l = condyle_l + translation * 1e3
    condyle_r = condyle_r + translation * 1e3
    axis = condyle_l - condyle_r
    axis /= np.linalg.norm(axis)
    slide = np.array([0.0, -0.2, 0.98])
    slide -= slide.dot(axis) * axis
    slide /= np.linalg.norm(slide)
    jaw_frame = Jaw(
        tmj_axis_point=tuple(float(v) for v in 0.5 * (condyle_l + condyle_r)),
        tmj_axis_direction=tuple(float(v) for v in axis),
        slide_direction=tuple(float(v) for v in slide),
        condyle_left=tuple(float(v) for v in condyle_l),
        condyle_right=tuple(float(v) for v in condyle_r),
    )

    # Landmarks on the mid-sagittal skin profile.
    skin_nodes = np.unique(skin)
    profile = skin_nodes[midline[skin_nodes]]
    pronasale = profile[np.argmax(x_mm[profile, 2])]
    # Nasion: the deepest profile point at the height of the eye openings (the
    # open skin loops off the midline above the nose).
    eyes = [
        loop
        for loop in others
        if abs(x_mm[loop, 0].mean()) > 15.0 and x_mm[loop, 1].mean() > x_mm[pronasale, 1]
    ]
    if not eyes:
        raise ArtisynthError(f"{directory}: no eye openings found in the skin surface")
    eye_y = np.concatenate([x_mm[loop, 1] for loop in eyes])
    level = profile[(x_mm[profile, 1] >= eye_y.min()) & (x_mm[profile, 1] <= eye_y.max())]
    nasion = level[np.argmin(x_mm[level, 2])] if len(level) else pronasale
    chin = profile[(x_mm[profile, 1] < -15.0) & (x_mm[profile, 1] > -60.0)]
    pogonion = chin[np.argmax(x_mm[chin, 2])] if len(chin) else lower

    def point(node: int) -> tuple[float, float, float]:
        return (float(x_mm[node, 0]), float(x_mm[node, 1]), float(x_mm[node, 2]))

    landmark_nodes = {
        "cheilion_l": int(left),
        "cheilion_r": int(right),
        "stomion_superius": int(upper),
        "stomion_inferius": int(lower),
        "pronasale": int(pronasale),
        "nasion": int(nasion),
        "pogonion": int(pogonion),
    }
    landmarks = {name: point(node) for name, node in landmark_nodes.items()}
    landmarks["stomion"] = tuple(float(v) for v in 0.5 * (x_mm[upper] + x_mm[lower]))  # type: ignore[assignment]

    muscles: list[BadinMuscle] = []
    transform = MODEL_FROM_SOURCE.T
    mirror = np.diag([1.0, -1.0, 1.0])
    for item in source.muscles:
        left_fibres = [(f @ transform + translation) * 1e3 for f in item.fibres_m]
        right_fibres = [(f @ mirror @ transform + translation) * 1e3 for f in item.fibres_m]
        muscles.append(BadinMuscle(f"{item.name}_l", "left", left_fibres))
        muscles.append(BadinMuscle(f"{item.name}_r", "right", right_fibres))
    muscles = clip_fibres(muscles, x_mm, triangles)

    avoid = [(loop, 6.0) for loop in others] + [(mouth, 3.5)]
    markers = _place_markers(x_mm, triangles, regions, avoid, x_mm[nasion, 1], seed)
    return BadinFace(
        nodes_m=nodes_m,
        tets=tets,
        tet_element=tet_element,
        triangles=triangles,
        regions=regions,
        fixed_nodes=fixed,
        jaw_nodes=jaw,
        muscles=muscles,
        jaw=jaw_frame,
        markers=markers,
        landmarks=landmarks,
        landmark_nodes=landmark_nodes,
        translation_m=translation,
        source=source,
        faces_recut=recut,
    )


# --- path (a): the original elements as a bundle -----------------------------------


def _embed_on_skin(
    x_mm: FloatArray, skin: IntArray, position: FloatArray
) -> tuple[int, FloatArray]:
    """(skin triangle, barycentric) of a marker placed on the front-facing skin."""
    hit, bary, _ = _ray_cast_front(position[None, :2], x_mm, skin)
    if hit[0] < 0:
        raise ArtisynthError(f"marker at {position.round(2).tolist()} mm is not over the skin")
    return int(hit[0]), bary[0]


def bundle_from_elements(
    face: BadinFace, radius_mm: float = DEFAULT_RADIUS_MM
) -> model_pb2.ModelBundle:
    """The model bundle of the original elements split into tets (path a).

    Raises:
        ArtisynthError: a muscle that gets no tet at this radius.
    """
    bundle = model_pb2.ModelBundle(format_version=model_pb2.BUNDLE_FORMAT_VERSION_CURRENT)
    bundle.nodes.extend(face.nodes_m.ravel().tolist())
    bundle.tets.extend(face.tets.ravel().tolist())
    x_mm = face.nodes_m * 1e3
    centroids = x_mm[face.tets].mean(axis=1)
    tet_muscle, tet_fibre = assign_muscles(centroids, face.muscles, radius_mm)
    names = sorted(MATERIALS)
    muscle_material = names.index("muscle")
    bundle.tet_material.extend(
        np.where(tet_muscle >= 0, muscle_material, names.index("fat")).tolist()
    )
    bundle.tet_muscle.extend(tet_muscle.tolist())
    bundle.tet_fiber.extend(tet_fibre.ravel().tolist())
    for name in names:
        material = MATERIALS[name]
        bundle.materials.add(
            name=name,
            mu10_pa=material.mu10_pa,
            mu01_pa=material.mu01_pa,
            kappa_pa=material.kappa_pa,
            density_kg_m3=material.density_kg_m3,
        )
    counts = np.bincount(tet_muscle[tet_muscle >= 0], minlength=len(face.muscles))
    sides = {"left": model_pb2.Muscle.SIDE_LEFT, "right": model_pb2.Muscle.SIDE_RIGHT}
    for m, muscle in enumerate(face.muscles):
        if counts[m] == 0:
            raise ArtisynthError(
                f"muscle {muscle.name} contains no tet centroid within {radius_mm} mm of its "
                "fibres; use a larger radius"
            )
        bundle.muscles.add(
            name=muscle.name,
            side=sides[muscle.side],
            sigma_max_pa=SIGMA_MAX_PA,
            material_id=muscle_material,
            tet_count=int(counts[m]),
            radius_m=radius_mm * 1e-3,
            fiber_count=len(muscle.fibres_mm),
        )
    bundle.fixed_nodes.extend(face.fixed_nodes.tolist())
    bundle.jaw_nodes.extend(face.jaw_nodes.tolist())
    jaw = face.jaw
    frame = bundle.jaw
    frame.tmj_axis_point.extend([v * 1e-3 for v in jaw.tmj_axis_point])
    frame.tmj_axis_direction.extend(jaw.tmj_axis_direction)
    frame.slide_direction.extend(jaw.slide_direction)
    frame.condyle_left.extend([v * 1e-3 for v in jaw.condyle_left])
    frame.condyle_right.extend([v * 1e-3 for v in jaw.condyle_right])
    frame.opening_min_deg, frame.opening_max_deg = jaw.opening_range_deg
    frame.slide_min_m, frame.slide_max_m = (v * 1e-3 for v in jaw.slide_range_mm)
    skin = face.skin_triangles
    bundle.skin_triangles.extend(skin.ravel().tolist())
    bundle.cavity_triangles.extend(
        face.triangles[face.regions == REGIONS.index("cavity")].ravel().tolist()
    )
    for marker in face.markers:
        triangle, bary = _embed_on_skin(x_mm, skin, np.array(marker.position))
        bary = np.clip(bary, 0.0, None)
        bary /= bary.sum()
        bundle.markers.add(
            name=marker.name,
            triangle=triangle,
            barycentric=bary.tolist(),
            offset_m=0.0,
            rigid=marker.rigid,
        )
    for name in sorted(face.landmarks):
        bundle.landmarks.add(name=name, position=[v * 1e-3 for v in face.landmarks[name]])
    bundle.build.physeme_version = physeme.__version__
    bundle.build.actual_tets = len(face.tets)
    bundle.build.spec_sha256 = face.source.sha256()
    bundle.build.max_marker_distance_m = 0.0
    return bundle


def _skin_surface(bundle: model_pb2.ModelBundle) -> tuple[list[int], IntArray]:
    skin = np.asarray(bundle.skin_triangles, dtype=np.int64)
    vertices = np.unique(skin)
    index = np.full(len(bundle.nodes) // 3, -1, dtype=np.int64)
    index[vertices] = np.arange(len(vertices))
    return vertices.tolist(), index[skin].reshape(-1, 3)


def _skin_obj(nodes_mm: FloatArray, vertices: list[int], triangles: IntArray) -> str:
    lines = ["# physeme skin surface (model bundle), millimetres"]
    # "%.10g", as the C++ writer's printf.
    lines += [
        f"v {nodes_mm[n, 0]:.10g} {nodes_mm[n, 1]:.10g} {nodes_mm[n, 2]:.10g}" for n in vertices
    ]
    lines.append("g skin")
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles.tolist()]
    return "\n".join(lines) + "\n"


def _skin_ply(nodes_mm: FloatArray, vertices: list[int], triangles: IntArray) -> str:
    lines = [
        "ply",
        "format ascii 1.0",
        "comment physeme skin surface, millimetres",
        f"element vertex {len(vertices)}",
        "property double x",
        "property double y",
        "property double z",
        f"element face {len(triangles)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [
        f"{nodes_mm[n, 0]:.10g} {nodes_mm[n, 1]:.10g} {nodes_mm[n, 2]:.10g}" for n in vertices
    ]
    lines += [f"3 {a} {b} {c}" for a, b, c in triangles.tolist()]
    return "\n".join(lines) + "\n"


def write_bundle(bundle: model_pb2.ModelBundle, out: Path, overwrite: bool = False) -> str:
    """Writes a bundle directory exactly as ``physeme-model build`` lays it out
    (model.pb, skin.obj, skin.ply, manifest.json), atomically; returns model.pb's SHA-256.

    Raises:
        ArtisynthError: ``out`` exists (without ``overwrite``, or is not a bundle), or
            its parent does not.
    """
    out = Path(os.path.abspath(out))
    if not out.parent.is_dir():
        raise ArtisynthError(f"{out}: parent directory {out.parent} does not exist")
    replacing = out.exists()
    if replacing:
        if not overwrite:
            raise ArtisynthError(f"{out}: already exists (pass --force to replace a bundle)")
        if not (out / "manifest.json").exists():
            raise ArtisynthError(f"{out}: exists and is not a model bundle; not replacing it")
    model = bundle.SerializeToString(deterministic=True)
    nodes_mm = np.asarray(bundle.nodes, dtype=np.float64).reshape(-1, 3) * 1e3
    vertices, triangles = _skin_surface(bundle)
    obj = _skin_obj(nodes_mm, vertices, triangles)
    ply = _skin_ply(nodes_mm, vertices, triangles)

    def sha(data: bytes) -> str:
        return hashlib.sha256(data).hexdigest()

    digest = sha(model)
    manifest = {
        "format": "physeme-model-bundle",
        "format_version": bundle.format_version,
        "model_pb_sha256": digest,
        "spec_sha256": bundle.build.spec_sha256,
        "physeme_version": bundle.build.physeme_version,
        "files": {"model.pb": digest, "skin.obj": sha(obj.encode()), "skin.ply": sha(ply.encode())},
        "counts": {
            "nodes": len(bundle.nodes) // 3,
            "tets": len(bundle.tets) // 4,
            "muscles": len(bundle.muscles),
            "materials": len(bundle.materials),
            "markers": len(bundle.markers),
            "rigid_markers": sum(m.rigid for m in bundle.markers),
            "landmarks": len(bundle.landmarks),
            "skin_triangles": len(bundle.skin_triangles) // 3,
            "cavity_triangles": len(bundle.cavity_triangles) // 3,
            "fixed_nodes": len(bundle.fixed_nodes),
            "jaw_nodes": len(bundle.jaw_nodes),
        },
    }
    temp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    try:
        (temp / "model.pb").write_bytes(model)
        (temp / "skin.obj").write_text(obj)
        (temp / "skin.ply").write_text(ply)
        # nlohmann::json orders keys; dump(2) is json.dumps(indent=2, sort_keys=True).
        (temp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        if replacing:
            out.rename(old)
        temp.rename(out)
        if replacing:
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        if replacing and not out.exists() and old.exists():
            old.rename(out)
        raise
    return digest


# --- path (b): an anatomy spec for physeme-model build ------------------------------


def winding_numbers(points: FloatArray, x: FloatArray, triangles: IntArray) -> FloatArray:
    """Generalized winding number of each point w.r.t. the closed outward surface
    (≈ 1 inside, ≈ 0 outside; Van Oosterom–Strackee solid angles)."""
    tri = x[triangles]
    result = np.empty(len(points))
    for i, p in enumerate(points):
        a, b, c = tri[:, 0] - p, tri[:, 1] - p, tri[:, 2] - p
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        numerator = np.einsum("ij,ij->i", a, np.cross(b, c))
        denominator = (
            la * lb * lc
            + np.einsum("ij,ij->i", a, b) * lc
            + np.einsum("ij,ij->i", b, c) * la
            + np.einsum("ij,ij->i", c, a) * lb
        )
        result[i] = np.sum(2.0 * np.arctan2(numerator, denominator)) / (4.0 * np.pi)
    return result


def clip_fibres(
    muscles: Sequence[BadinMuscle], x: FloatArray, triangles: IntArray
) -> list[BadinMuscle]:
    """The muscles with only their fibre points inside the flesh (a few fibre ends
    of the source lie in bone or air; the builder refuses points outside).

    Args:
        x: N × 3 node positions, mm; triangles: the closed outward boundary.
    Raises:
        ArtisynthError: a fibre with fewer than 2 points inside.
    """
    out = []
    for muscle in muscles:
        kept = []
        for k, fibre in enumerate(muscle.fibres_mm):
            inside = fibre[winding_numbers(fibre, x, triangles) > 0.5]
            if len(inside) < 2:
                raise ArtisynthError(
                    f"muscle {muscle.name}: fibre {k} has fewer than 2 points inside the flesh"
                )
            kept.append(inside)
        out.append(BadinMuscle(muscle.name, muscle.side, kept))
    return out


def _segments_cross(p: FloatArray, q: FloatArray, tri: FloatArray) -> npt.NDArray[np.bool_]:
    """Whether each open segment p→q (K × 3) crosses triangle tri (K × 3 × 3)."""
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = q - p
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - a
    u = inv * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, qv)
    t = inv * np.einsum("ij,ij->i", e2, qv)
    result: npt.NDArray[np.bool_] = (
        ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < 1 - 1e-9)
    )
    return result


def intersecting_pairs(x: FloatArray, triangles: IntArray) -> IntArray:
    """K × 2 indices of triangles that cross each other (sharing no vertex)."""
    from scipy.spatial import cKDTree  # type: ignore[import-untyped]

    tri = x[triangles]
    centre = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
    pairs = cKDTree(centre).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    close = np.linalg.norm(centre[i] - centre[j], axis=1) <= radius[i] + radius[j]
    shared = (triangles[i][:, :, None] == triangles[j][:, None, :]).any(axis=(1, 2))
    i, j = i[close & ~shared], j[close & ~shared]
    hit = np.zeros(len(i), dtype=bool)
    for first, second in ((i, j), (j, i)):
        for k in range(3):
            hit |= _segments_cross(tri[first, k], tri[first, (k + 1) % 3], tri[second])
    return np.column_stack([i[hit], j[hit]]).astype(np.int64)


def untangle_surface(
    x: FloatArray, triangles: IntArray, max_rounds: int = 50
) -> tuple[FloatArray, int]:
    """Removes self-intersections of a closed surface by smoothing the vertices of
    the crossing triangles toward their neighbours' mean, a little per round.

    The Badin mesh's lip corners fold through each other (harmless for its own
    elements, fatal for TetGen); this moves a few vertices there by ~1 mm.

    Returns:
        (the new V × 3 positions, the number of vertices moved).
    Raises:
        ArtisynthError: still self-intersecting after ``max_rounds``.
    """
    x = x.copy()
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    neighbours: dict[int, set[int]] = {}
    for a, b in edges.tolist():
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    moved: set[int] = set()
    for _ in range(max_rounds):
        pairs = intersecting_pairs(x, triangles)
        if len(pairs) == 0:
            return x, len(moved)
        nodes = np.unique(triangles[pairs.ravel()])
        means = np.array([x[sorted(neighbours[n])].mean(axis=0) for n in nodes.tolist()])
        x[nodes] = 0.7 * x[nodes] + 0.3 * means
        moved.update(nodes.tolist())
    raise ArtisynthError(
        f"the boundary surface still intersects itself after {max_rounds} smoothing rounds "
        f"({len(intersecting_pairs(x, triangles))} crossing triangle pairs)"
    )


def write_spec(face: BadinFace, out: Path, radius_mm: float = DEFAULT_RADIUS_MM) -> AnatomySpec:
    """Writes the face as an anatomy spec (mm) for ``physeme-model build`` (path b).

    The surface is the original boundary (its nodes renumbered, regions from the
    node sets); muscles, jaw, markers and landmarks are those of the original-element
    bundle.
    """
    used = np.unique(face.triangles)
    index = np.full(len(face.nodes_m), -1, dtype=np.int64)
    index[used] = np.arange(len(used))
    spec = AnatomySpec(
        materials=dict(MATERIALS),
        default_material="fat",
        muscles=[
            Muscle(
                name=m.name,
                side="left" if m.side == "left" else "right",
                radius_mm=radius_mm,
                sigma_max_pa=SIGMA_MAX_PA,
                fibers=[[tuple(float(v) for v in p) for p in f] for f in m.fibres_mm],
            )
            for m in face.muscles
        ],
        landmarks=face.landmarks,
        jaw=face.jaw,
        markers=face.markers,
    )
    surface = index[face.triangles]
    vertices, _ = untangle_surface(face.nodes_m[used] * 1e3, surface)
    write_anatomy_spec(out, spec, vertices, surface, face.regions)
    return spec


# --- both ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportSummary:
    """What an import wrote (JSON-ready with :meth:`as_dict`)."""

    bundle: Path
    method: str  # "elements" or "tetgen"
    faces_recut: int
    source_nodes: int
    source_elements: int
    source_wedges: int
    nodes: int
    tets: int
    muscles: int
    markers: int
    rigid_markers: int
    fixed_nodes: int
    jaw_nodes: int
    bundle_sha256: str
    translation_m: list[float]
    spec: Path | None = None
    build: dict[str, object] | None = None

    def as_dict(self) -> dict[str, object]:
        data = {k: (str(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items()}
        return data


def import_artisynth(
    directory: Path,
    out: Path,
    tets: int | None = None,
    radius_mm: float = DEFAULT_RADIUS_MM,
    seed: int = 0,
    spec_dir: Path | None = None,
    overwrite: bool = False,
    builder: Path | None = None,
    quality: float = DEFAULT_REMESH_QUALITY,
) -> ImportSummary:
    """Imports the Badin face into the bundle directory ``out``.

    Args:
        tets: None: the original elements split into tets (path a); N: the boundary
            re-meshed by TetGen at about N tets (path b, through ``physeme-model build``).
        radius_mm: tube radius around the fibres.
        seed: marker jitter seed.
        spec_dir: path b only: keep the anatomy spec there (default: a temporary folder).
        quality: path b only: TetGen's radius-edge bound (``physeme-model build
            --quality``).
        builder: the ``physeme-model`` executable (default: found as usual).

    Raises:
        ArtisynthError / PhysemeError: bad source, destination or build.
    """
    from physeme.model.bundle import read_bundle
    from physeme.settings import find_executable

    face = load_face(directory, radius_mm=radius_mm, seed=seed)
    source = face.source
    build_info: dict[str, object] | None = None
    if tets is None:
        digest = write_bundle(bundle_from_elements(face, radius_mm), out, overwrite)
        method = "elements"
    else:
        method = "tetgen"
        binary = builder or find_executable("physeme-model")
        with tempfile.TemporaryDirectory(prefix="badin-spec-") as temp:
            spec_path = spec_dir or Path(temp) / "spec"
            write_spec(face, spec_path, radius_mm)
            command = [
                str(binary),
                "build",
                str(spec_path),
                str(out),
                "--tets",
                str(tets),
                "--quality",
                str(quality),
                "--output",
                "json",
            ]
            if overwrite:
                command.append("--force")
            result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            message = result.stderr.strip().splitlines()[-1] if result.stderr.strip() else ""
            raise PhysemeError(f"physeme-model build failed ({result.returncode}): {message}")
        build_info = json.loads(result.stdout)
        digest = str(build_info.get("bundle_sha256", ""))
    model = read_bundle(out)
    return ImportSummary(
        bundle=out,
        method=method,
        faces_recut=face.faces_recut,
        source_nodes=len(source.nodes_m),
        source_elements=len(source.elements),
        source_wedges=int(source.wedge.sum()),
        nodes=len(model.nodes_m),
        tets=len(model.tets),
        muscles=len(model.muscle_names),
        markers=len(model.marker_names),
        rigid_markers=int(model.marker_rigid.sum()),
        fixed_nodes=len(model.fixed_nodes),
        jaw_nodes=len(model.jaw_nodes),
        bundle_sha256=digest or model.sha256,
        translation_m=[float(v) for v in face.translation_m],
        spec=spec_dir if tets is not None else None,
        build=build_info,
    )
