"""Importing the ICT-FaceKit head as an anatomy spec (and, through the builder, a model).

:func:`import_ict` reads ``generic_neutral_mesh.obj`` of an ICT-FaceKit folder (cm,
quads; x to the subject's left, y up, z forward — the generated face's axes) and
writes an anatomy spec (:mod:`physeme.model.spec`) of its face:

* **skin**: the ICT face region (vertices 0–9408), cut in front of the ears, above
  the neck and below the hairline, triangulated and coarsened by half-edge
  collapses, so every skin vertex *is an ICT vertex* at its ICT position (mm);
  the nostrils' insides (hidden from the front) are left out, and the eye openings,
  the nostrils and the alar creases are closed by caps (free ``cavity`` faces; the
  eyes' recessed);
* **bone interface**: an inward offset of the skin: the skin smoothed until the
  nose, lips and cheeks are gone (the mouth zipped shut for it), moved in along the
  smoothed normals by the soft-tissue depth of the forensic tables (the generated
  face's :func:`tissue_depth`: forehead 5 mm, lips 12–13, chin 11, buccal 20, ...;
  at least ``min_thickness_mm`` of flesh everywhere), so the flesh is thick where the
  face has features and thin over the forehead;
* **mouth opening**: the lips' inner contour (the loop where the ICT mouth socket,
  vertices 11248–13293, joins the face) goes through the shell as a slit; its walls
  and a band of the inner surface along them are free (``cavity``), and behind the
  lips the slit opens by ``mouth_opening_mm`` into the mouth. (The socket's own
  surface is not meshed: the flesh ends at the lips' back, as in the generated face.)
  Unlike the generated face, the lips' backs over the incisors and canines rest on
  the teeth: they slide on the maxilla (upper lip) and the mandible (lower lip)
  (``slide_fixed``/``slide_jaw``: free along the teeth, neither into them nor away),
  all but ``lip_backing_from_slit_mm`` along the slit and the corners beyond
  ``lip_backing_half_width_mm`` (the inverse has no lip–teeth contact, so the lips
  follow the teeth where they would lean on them);
* **jaw interface**: the inner surface of the lower face (below the occlusal level,
  outside the lips and outside a free band between the jaws at the sides, which here
  reaches down over the mandible's body, ``jaw_free_below_mm``) is ``bone_jaw``
  (or, with ``IctOptions.sliding``'s "jaw_body", ``slide_jaw`` beside that band);
  above it ``bone_fixed`` (the generated face's rule); the cut rim is free along that
  band except in front of the ear above the occlusal level (``rim_held_above_mm``),
  where the parotid fascia holds it. The hinge is the ICT rig's:
  the lower teeth's rotation from the neutral mesh to ``jawOpen.obj`` when the folder
  has it, else an anatomical estimate in front of the ears;
* **muscles**: the generated face's 39-muscle template (:func:`generate.muscles`)
  placed through a thin-plate-spline warp of the generated face's plane onto the ICT
  face, fixed by the 68 Multi-PIE landmarks (template positions in
  :data:`TEMPLATE_LANDMARKS`), each template depth interpolated between the bone
  interface and the skin, the peak stress scaled by ``muscle_stress_scale``;
  after them the ICT face's own muscles (:data:`ICT_MUSCLES`: incisivi, the lateral
  cheek's SMAS lift, the risorius' lateral slips, the nasolabial fold's dermal
  insertions and the depressor septi), placed the same way; each fan
  (seven fibres, the brow's three: ``IctOptions.fan_fibres``) driven fibre by fibre, as
  fascicles (:func:`fascicles`, ``IctOptions.fascicles``), and the sphincters' segments
  in parts along them (:func:`split_along`, ``IctOptions.parts_along_by_prefix``);
* **markers** on skin vertices ~8 mm apart over the face, named ``ict_<vertex id>``
  (:func:`marker_vertex_ids` reads the ids back), so a marker target can be read off
  any ICT-topology mesh (:func:`read_obj_vertices`).

Everything is deterministic. Lengths in this module are millimetres unless a name
says otherwise.
"""

from __future__ import annotations

import heapq
import json
import math
import re
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.interpolate import RBFInterpolator  # type: ignore[import-untyped]
from scipy.spatial import cKDTree  # type: ignore[import-untyped]

from physeme.errors import PhysemeError
from physeme.model.generate import (
    CHEEK_BAND,
    MOUTH_HALF_WIDTH,
    OCCLUSAL_Y,
    SIDES,
    _fan,
    _inner_regions,
    behind_lips,
    muscles,
    template_fan_fibres,
    tissue_depth,
)
from physeme.model.spec import (
    REGIONS,
    AnatomySpec,
    Jaw,
    Marker,
    Material,
    Muscle,
    Pressure,
    Vec3,
    fascicle_name,
    muscle_of,
    write_spec,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NEUTRAL_MESH = "generic_neutral_mesh.obj"
ICT_VERTEX_COUNT = 26719
FACE_VERTICES = (0, 9409)  # [first, end) of the face region
MOUTH_SOCKET_VERTICES = (11248, 13294)
CM_TO_MM = 10.0

#: The 68 Multi-PIE landmarks as ICT vertex ids (0-based), in the standard order.
LANDMARK_VERTICES: tuple[int, ...] = (
    1225, 1888, 1052, 367, 1719, 1722, 2199, 1447, 966, 3661, 4390, 3927, 3924, 2608, 3272,
    4088, 3443, 268, 493, 1914, 2044, 1401, 3615, 4240, 4114, 2734, 2509, 978, 4527, 4942,
    4857, 1140, 2075, 1147, 4269, 3360, 1507, 1542, 1537, 1528, 1518, 1511, 3742, 3751,
    3756, 3721, 3725, 3732, 5708, 5695, 2081, 0, 4275, 6200, 6213, 6346, 6461, 5518, 5957,
    5841, 5702, 5711, 5533, 6216, 6207, 6470, 5517, 5966,
)  # fmt: skip


def _template_landmarks() -> FloatArray:
    """Where the 68 landmarks lie on the generated face: (x, y) mm, stomion at 0.

    Written from the generated face's anatomy (generate.py): mouth corners at
    x = ±25 on the slit y = 0, labrale superius/inferius at y = 7/−8, subnasale 22,
    pronasale 32, nasion 70, eyes centred at (±32, 58) 30 mm wide, brows ~22 mm
    above the eyes, menton −50; the face contour runs over the zygomas (x ≈ ±67 at
    the eyes) to the mandible's angle below the masseter (−63, −40) and the chin, so
    that every template muscle lies inside it. Index 0 is on the subject's right (−x).
    """
    right_contour = [
        (-67.0, 66.0), (-67.5, 46.0), (-67.5, 27.0), (-67.0, 8.0), (-65.0, -14.0),
        (-63.0, -40.0), (-46.0, -48.5), (-24.0, -50.5),
    ]  # fmt: skip
    contour = right_contour + [(0.0, -51.0)] + [(-x, y) for x, y in reversed(right_contour)]
    right_brow = [(-52.0, 75.0), (-44.0, 80.0), (-33.5, 82.5), (-22.0, 82.0), (-11.0, 80.0)]
    brows = right_brow + [(-x, y) for x, y in reversed(right_brow)]
    nose = [(0.0, 70.0), (0.0, 58.0), (0.0, 46.0), (0.0, 33.0)]
    nostrils = [(-12.0, 23.0), (-6.0, 22.0), (0.0, 22.0), (6.0, 22.0), (12.0, 23.0)]
    # Eye of the subject's right: outer corner, upper lid ×2, inner corner, lower lid ×2.
    right_eye = [(-46.0, 58.0), (-40.0, 62.0), (-29.0, 62.5), (-18.0, 58.0),
                 (-29.0, 55.0), (-40.0, 55.0)]  # fmt: skip
    # Left eye in the Multi-PIE order: inner corner, upper ×2, outer corner, lower ×2.
    left_eye = [(18.0, 58.0), (29.0, 62.5), (40.0, 62.0), (46.0, 58.0), (40.0, 55.0),
                (29.0, 55.0)]  # fmt: skip
    outer_lip = [
        (-25.0, 0.0), (-17.0, 4.5), (-7.3, 7.5), (0.0, 7.0), (7.3, 7.5), (17.0, 4.5),
        (25.0, 0.0), (18.0, -5.5), (10.3, -7.5), (0.0, -8.0), (-10.3, -7.5), (-18.0, -5.5),
    ]  # fmt: skip
    inner_lip = [
        (-23.5, 0.0), (-10.0, 0.8), (0.0, 0.8), (10.0, 0.8), (23.5, 0.0), (10.7, -0.8),
        (0.0, -0.8), (-10.7, -0.8),
    ]  # fmt: skip
    points = contour + brows + nose + nostrils + right_eye + left_eye + outer_lip + inner_lip
    assert len(points) == 68
    return np.array(points, dtype=np.float64)


#: The 68 landmarks' (x, y) in the generated face's plane (see _template_landmarks).
TEMPLATE_LANDMARKS: FloatArray = _template_landmarks()


#: The ICT face's intraoral pressure actuators (IctOptions.intraoral_pressure_pa): air in
#: the left and in the right half of the mouth (a one-sided puff fills one buccal
#: vestibule; both together are the whole mouth's pressure).
INTRAORAL_PRESSURES: dict[str, Literal["left", "right"]] = {
    "intraoral_pressure_l": "left",
    "intraoral_pressure_r": "right",
}


class IctError(PhysemeError):
    """An ICT-FaceKit folder or mesh that cannot be imported or read."""


#: Muscles the ICT face adds to the template (the generated face keeps its 39): for
#: the left side, (name, origin (x, y, depth), insertion, radius mm, fan spread mm) in
#: the template's frame (depth 0 at the bone interface, 1 at the skin).
ICT_MUSCLES: dict[
    str, tuple[tuple[float, float, float], tuple[float, float, float], float, float]
] = {
    # The superficial fascia of the lateral cheek (SMAS, with the upper platysma
    # fibres) drawn toward the zygomatic arch: in a smile the whole lower cheek beside
    # the mouth rises and moves toward the ear. The origin lies deep over the zygoma,
    # where the flesh is held by the bone, so the pull has an anchor (an origin in the
    # free flesh of the cheek only draws the cheek toward the mouth).
    "cheek_lift": ((66.0, 26.0, 0.35), (42.0, -26.0, 0.75), 4.0, 16.0),
    # The risorius' lateral slips from the parotid fascia in front of the ear (anchored
    # there: the cut rim is held above the occlusal level, IctOptions.rim_held_above_mm):
    # the cheek below the corner drawn toward the ear (stretch).
    "cheek_draw": ((68.0, 12.0, 0.3), (40.0, -20.0, 0.7), 3.5, 10.0),
    # Incisivus labii superioris/inferioris: from the alveolar bone over the lateral
    # incisors (deep, behind the lip) to the modiolus; they draw the corners medially
    # and forward along the dental arch (pucker).
    "incisivus_superior": ((8.0, 10.0, 0.1), (25.0, 1.5, 0.5), 2.5, 3.0),
    "incisivus_inferior": ((8.0, -12.0, 0.1), (25.0, -1.5, 0.5), 2.5, 3.0),
    # The nasolabial fold's dermal insertions (slips of the upper lip's elevators and of
    # the SMAS into the fold's skin): from deep over the maxilla lateral of the fold to
    # the skin along it, the fan spanning the fold from beside the ala (template
    # (15.6, 25.7)) to beside the corner (28.4, 4.3). When the upper lip rises the fold
    # deepens: in ICT's mouthUpperUp_L the skin in it moves up and back while the cheek
    # beside it bulges forward; without them the fits bulged the fold forward too.
    # Measured at 27k tets (seven fascicles per fan), without | with: mouthUpperUp_L
    # 0.798 | 0.801, mouthPress_L 0.784 | 0.803, cheekPuff_L 0.861 | 0.866, mouthFrown_L
    # 0.890 | 0.890, mouthLowerDown_L 0.846 | 0.846, jawLeft 0.909 | 0.918 (the six's
    # mean 0.848 | 0.854); smile 0.841 | 0.854, stretch 0.827 | 0.839, pucker 0.825 |
    # 0.839, jawOpen 0.932 | 0.931. The origin at depth 0.35 instead of 0.1 (its tube
    # clear of the flesh that slides on the maxilla): the six's mean 0.849.
    "nasolabial": ((32.0, 21.0, 0.1), (22.0, 15.0, 0.9), 3.0, 25.0),
    # Depressor septi nasi: from the incisive fossa of the maxilla over the central
    # incisors (deep, behind the upper lip) up to the columella's base; it draws the
    # nose's tip down and back. In ICT's mouthPucker the tip and the columella move
    # 1-1.2 mm down and 1.2-1.8 mm back; without it the fits left them in place or
    # pushed them up with the lip (2-2.5 mm errors there). One fascicle a side (a
    # small muscle, 2 mm across). Measured at 27k tets, without | with: mouthPucker
    # 0.839 | 0.873, mouthUpperUp_L 0.801 | 0.814, mouthStretch_L 0.839 | 0.825 (the
    # same muscles at other levels: the depressor stays near rest), mouthPress_L
    # 0.803 | 0.781 (with three fascicles a side 0.816: the press' fit varies by 0.02
    # with any change to the actuators).
    "depressor_septi": ((4.0, 12.0, 0.1), (2.5, 26.0, 0.8), 2.0, 2.0),
    # Levator palpebrae superioris: from deep under the orbit's roof (behind the brow,
    # near the bone) to the upper lid above its margin (template margin y ≈ 62.5-64.7);
    # it lifts and retracts the upper lid (eyeWide, and the lids following an upward
    # gaze), which nothing else in the face does: the orbicularis oculi only closes
    # the lids and the frontalis lifts the brow. Three fascicles across the lid. At
    # full drive (27k tets) the upper lid's margin rises 3.2 mm and moves 2 mm back at
    # its middle (ICT 3751), 2.0 mm at its lateral end, the lower lid's 0.5 mm, the
    # skin over the lid's fold (ICT 4173) 3.1 mm. A lower insertion (at the margin,
    # y 62) lifted the lower lid more than the upper (the flesh behind the eye's
    # opening is one plug); a shorter, shallower path (72 → 65, depth 0.02 → 0.55)
    # lifted the margin only 2.1 mm.
    "levator_palpebrae": ((32.0, 75.0, 0.05), (32.0, 65.5, 0.6), 2.0, 12.0),
}


def ict_muscles(
    place: Callable[[float, float, float], Vec3],
    names: Sequence[str],
    fan_fibres: Callable[[str], int] = template_fan_fibres,
) -> list[Muscle]:
    """The ICT face's muscles beyond the template (:data:`ICT_MUSCLES`, both sides),
    placed like the template's (``place``: template (x, y, depth) → face, mm;
    ``fan_fibres(name)``: the fibres across the fan, the template's by default)."""
    out: list[Muscle] = []
    for name in names:
        if name not in ICT_MUSCLES:
            raise IctError(f"no ICT muscle {name!r} (known: {', '.join(ICT_MUSCLES)})")
        origin, insertion, radius, spread = ICT_MUSCLES[name]
        for side, sign in SIDES:
            o = (sign * origin[0], origin[1], origin[2])
            i = (sign * insertion[0], insertion[1], insertion[2])
            out.append(
                Muscle(
                    name=f"{name}_{side[0]}",
                    side=side,
                    radius_mm=radius,
                    fibers=_fan(o, i, spread, fan_fibres(name), place=place),
                )
            )
    return out


def _fibres_by_muscle(muscle_set: Sequence[Muscle]) -> list[tuple[str, list[FloatArray]]]:
    """(muscle, its fibres) with the fascicles of one muscle together, in order: the
    preview draws a muscle in one colour, with one entry in its legend."""
    grouped: dict[str, list[FloatArray]] = {}
    for muscle in muscle_set:
        grouped.setdefault(muscle_of(muscle.name), []).extend(np.array(f) for f in muscle.fibers)
    return list(grouped.items())


def fascicles(muscle_set: Sequence[Muscle]) -> list[Muscle]:
    """Every muscle of several fibres (the template's fans) as separately driven
    fascicles, one per fibre, in its place in the list (:func:`fascicle_name`). The
    fibres are numbered across the fan, the right side's in the mirror order of the
    left's, so fascicle k of a right muscle is the mirror image of the left's."""
    out: list[Muscle] = []
    for muscle in muscle_set:
        if len(muscle.fibers) == 1:
            out.append(muscle)
            continue
        # The template mirrors a left fan's points, which reverses the offsets across it.
        fibres = muscle.fibers[::-1] if muscle.side == "right" else muscle.fibers
        out += [
            muscle.model_copy(
                update={"name": fascicle_name(muscle.name, muscle.side, k), "fibers": [fibre]}
            )
            for k, fibre in enumerate(fibres, start=1)
        ]
    return out


def split_along(muscle: Muscle, parts: int) -> list[Muscle]:
    """A muscle of one fibre as ``parts`` consecutive fascicles along it (equal arc
    lengths; :func:`fascicle_name`, numbered from the fibre's start): a sphincter's
    segment is not one motor unit either, and its medial and lateral parts act apart."""
    if parts <= 1:
        return [muscle]
    if len(muscle.fibers) != 1:
        raise IctError(f"{muscle.name}: only a muscle of one fibre splits along it")
    points = np.array(muscle.fibers[0], dtype=np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    cuts = np.linspace(0.0, arc[-1], parts + 1)
    out = []
    for k in range(parts):
        inner = (arc > cuts[k]) & (arc < cuts[k + 1])
        at = np.concatenate([[cuts[k]], arc[inner], [cuts[k + 1]]])
        piece = np.column_stack([np.interp(at, arc, points[:, j]) for j in range(3)])
        out.append(
            muscle.model_copy(
                update={
                    "name": fascicle_name(muscle.name, muscle.side, k + 1),
                    "fibers": [[tuple(map(float, q)) for q in piece]],
                }
            )
        )
    return out


# --- reading OBJ ------------------------------------------------------------------


def read_obj(path: Path) -> tuple[FloatArray, list[list[int]]]:
    """Vertices (as in the file) and polygons (0-based vertex indices) of an OBJ file.

    Raises:
        IctError: the file is missing or has no vertices.
    """
    try:
        text = path.read_text()
    except OSError as err:
        raise IctError(f"{path}: cannot read ({err.strerror})") from err
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("v "):
            parts = line.split()
            try:
                vertices.append([float(parts[1]), float(parts[2]), float(parts[3])])
            except (IndexError, ValueError) as err:
                raise IctError(f"{path}:{number}: bad vertex line {line!r}") from err
        elif line.startswith("f "):
            faces.append([int(token.split("/")[0]) - 1 for token in line.split()[1:]])
    if not vertices:
        raise IctError(f"{path}: no vertices (not an OBJ mesh?)")
    return np.array(vertices, dtype=np.float64), faces


def read_obj_vertices(path: Path, expected: int | None = ICT_VERTEX_COUNT) -> FloatArray:
    """The vertices of an ICT-topology OBJ file in millimetres (the file is in cm).

    Raises:
        IctError: unreadable, or not ``expected`` vertices (not ICT topology).
    """
    vertices, _ = read_obj(path)
    if expected is not None and len(vertices) != expected:
        raise IctError(
            f"{path}: {len(vertices)} vertices; an ICT-FaceKit mesh has {expected} "
            "(same vertex order as generic_neutral_mesh.obj)"
        )
    return vertices * CM_TO_MM


# --- the warp between the generated face's plane and the ICT face -----------------


@dataclass(frozen=True)
class LandmarkWarp:
    """Thin-plate splines between the template plane and the ICT face's frontal (x, y)."""

    to_face: RBFInterpolator
    to_template: RBFInterpolator

    @staticmethod
    def fit(face_xy: FloatArray, template_xy: FloatArray = TEMPLATE_LANDMARKS) -> LandmarkWarp:
        return LandmarkWarp(
            to_face=RBFInterpolator(template_xy, face_xy, kernel="thin_plate_spline", degree=1),
            to_template=RBFInterpolator(face_xy, template_xy, kernel="thin_plate_spline", degree=1),
        )


# --- mesh helpers -------------------------------------------------------------------


def _triangulate(vertices: FloatArray, polygons: Sequence[Sequence[int]]) -> IntArray:
    """Triangles of the polygons (quads split along their shorter diagonal)."""
    out: list[tuple[int, int, int]] = []
    for poly in polygons:
        if len(poly) == 4:
            a, b, c, d = poly
            if np.linalg.norm(vertices[a] - vertices[c]) <= np.linalg.norm(
                vertices[b] - vertices[d]
            ):
                out += [(a, b, c), (a, c, d)]
            else:
                out += [(a, b, d), (b, c, d)]
        else:
            out += [(poly[0], poly[k], poly[k + 1]) for k in range(1, len(poly) - 1)]
    return np.array(out, dtype=np.int64)


def _boundary_loops(faces: IntArray) -> list[list[int]]:
    """Boundary loops of an oriented triangle surface, each in the faces' edge direction."""
    directed = {
        (int(a), int(b)) for f in faces for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))
    }
    following: dict[int, list[int]] = defaultdict(list)
    for a, b in directed:
        if (b, a) not in directed:
            following[a].append(b)
    loops: list[list[int]] = []
    used: set[tuple[int, int]] = set()
    for start in sorted(following):
        for nxt in following[start]:
            if (start, nxt) in used:
                continue
            loop = [start]
            a, b = start, nxt
            while (a, b) not in used:
                used.add((a, b))
                loop.append(b)
                a, b = b, following[b][0]
            loops.append(loop[:-1])
    return loops


def _root(parent: list[int], i: int) -> int:
    """Union-find root with path halving."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _clean_manifold(faces: IntArray) -> IntArray:
    """Drops faces until every vertex's faces form one fan and one component remains."""
    faces = faces.copy()
    for _ in range(20):
        # Largest edge-connected component.
        edge_faces: dict[tuple[int, int], list[int]] = defaultdict(list)
        for i, f in enumerate(faces):
            for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
                edge_faces[(min(a, b), max(a, b))].append(i)
        parent = list(range(len(faces)))
        for users in edge_faces.values():
            for j in users[1:]:
                parent[_root(parent, j)] = _root(parent, users[0])
        roots = np.array([_root(parent, i) for i in range(len(faces))])
        keep = roots == np.bincount(roots).argmax()
        # Vertices whose remaining faces form more than one fan (bow ties) lose the
        # smaller fans.
        vertex_faces: dict[int, list[int]] = defaultdict(list)
        for i in map(int, np.flatnonzero(keep)):
            for v in faces[i]:
                vertex_faces[int(v)].append(int(i))
        for v, users in vertex_faces.items():
            fans: list[set[int]] = []
            for i in users:
                others = {int(u) for u in faces[i] if u != v}
                joined = [
                    fan for fan in fans if any(others & {int(u) for j in fan for u in faces[j]})
                ]
                merged = {i}.union(*joined) if joined else {i}
                fans = [fan for fan in fans if fan not in joined] + [merged]
            if len(fans) > 1:
                largest = max(fans, key=len)
                for fan in fans:
                    if fan is not largest:
                        keep[list(fan)] = False
        if keep.all():
            return faces
        faces = faces[keep]
    raise IctError("could not cut a manifold face surface out of the ICT mesh")


def _vertex_normals(vertices: FloatArray, faces: IntArray) -> FloatArray:
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], n)
    out /= np.linalg.norm(out, axis=1, keepdims=True) + 1e-12
    return out


# --- coarsening by half-edge collapse -----------------------------------------------


def _min_angle_deg(p: FloatArray) -> float:
    a, b, c = p
    angles = []
    for u, v, w in ((a, b, c), (b, c, a), (c, a, b)):
        e1, e2 = v - u, w - u
        denominator = np.linalg.norm(e1) * np.linalg.norm(e2)
        if denominator <= 0:
            return 0.0
        angles.append(math.degrees(math.acos(np.clip(np.dot(e1, e2) / denominator, -1, 1))))
    return min(angles)


def coarsen(
    vertices: FloatArray,
    faces: IntArray,
    spacing_mm: FloatArray,
    protected: set[int],
    boundary_tolerance: FloatArray,
) -> tuple[IntArray, IntArray]:
    """Coarsens a manifold triangle surface by half-edge collapses u → v.

    Surviving vertices keep their positions, so the result's vertices are a subset
    of the input's. Shortest edges (relative to ``spacing_mm`` per vertex) go first;
    a collapse is refused if it would change the topology (link condition), pull a
    boundary vertex off its loop by more than ``boundary_tolerance`` (per vertex, mm),
    flip or sharpen a triangle (normal turns > 40°, smallest angle < 14°), or make an
    edge longer than 1.6× the spacing. Stops when every edge is at least its spacing.

    Returns:
        (kept vertex indices into ``vertices``, faces over the kept vertices
        renumbered 0..K−1).
    """
    n = len(vertices)
    face_list = [list(map(int, f)) for f in faces]
    alive = [True] * len(face_list)
    vertex_faces: list[set[int]] = [set() for _ in range(n)]
    for i, f in enumerate(face_list):
        for v in f:
            vertex_faces[v].add(i)
    directed: dict[tuple[int, int], int] = {}
    for i, f in enumerate(face_list):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            directed[(a, b)] = i
    boundary_next: dict[int, int] = {}
    boundary_prev: dict[int, int] = {}
    for a, b in directed:
        if (b, a) not in directed:
            boundary_next[a] = b
            boundary_prev[b] = a
    removed = [False] * n
    version = [0] * n

    def neighbours(v: int) -> set[int]:
        return {u for i in vertex_faces[v] for u in face_list[i]} - {v}

    def cost(u: int, v: int) -> float:
        h = 0.5 * (spacing_mm[u] + spacing_mm[v])
        return float(np.linalg.norm(vertices[u] - vertices[v]) / h)

    heap: list[tuple[float, int, int, int, int]] = []

    def push_edges(v: int) -> None:
        for u in neighbours(v):
            for a, b in ((u, v), (v, u)):
                heapq.heappush(heap, (cost(a, b), a, b, version[a], version[b]))

    for v in range(n):
        if vertex_faces[v]:
            push_edges(v)

    def face_normal(p: FloatArray) -> FloatArray:
        nrm: FloatArray = np.cross(p[1] - p[0], p[2] - p[0])
        return nrm / (np.linalg.norm(nrm) + 1e-300)

    def can_collapse(u: int, v: int) -> bool:
        if u in protected:
            return False
        u_on_boundary = u in boundary_next
        if u_on_boundary:
            # Only along the loop, and only if the loop keeps its shape.
            if boundary_next[u] != v and boundary_prev[u] != v:
                return False
            other = boundary_prev[u] if boundary_next[u] == v else boundary_next[u]
            if other == v:
                return False
            # Loops keep at least 6 vertices.
            count, w = 1, boundary_next[u]
            while w != u and count < 6:
                w, count = boundary_next[w], count + 1
            if count < 6:
                return False
            a, b = vertices[v], vertices[other]
            t = np.clip(np.dot(vertices[u] - a, b - a) / (np.dot(b - a, b - a) + 1e-300), 0, 1)
            if np.linalg.norm(vertices[u] - (a + t * (b - a))) > boundary_tolerance[u]:
                return False
        shared = [i for i in vertex_faces[u] if v in face_list[i]]
        opposite = {w for i in shared for w in face_list[i]} - {u, v}
        if (neighbours(u) & neighbours(v)) != opposite:
            return False
        if not u_on_boundary and v in boundary_next and len(shared) != 2:
            return False
        limit = 1.6 * max(spacing_mm[u], spacing_mm[v])
        for i in vertex_faces[u]:
            if i in shared:
                continue
            f = face_list[i]
            old = vertices[f]
            new = vertices[[v if w == u else w for w in f]]
            if np.dot(face_normal(old), face_normal(new)) < math.cos(math.radians(40)):
                return False
            if _min_angle_deg(new) < 14.0:
                return False
        for w in neighbours(u) - {v}:
            if np.linalg.norm(vertices[w] - vertices[v]) > limit:
                return False
        return True

    while heap:
        c, u, v, vu, vv = heapq.heappop(heap)
        if c >= 1.0:
            break
        if removed[u] or removed[v] or version[u] != vu or version[v] != vv:
            continue
        if not can_collapse(u, v):
            continue
        for i in list(vertex_faces[u]):
            f = face_list[i]
            if v in f:
                alive[i] = False
                for w in f:
                    if w != u:
                        vertex_faces[w].discard(i)
            else:
                face_list[i] = [v if w == u else w for w in f]
                vertex_faces[v].add(i)
        vertex_faces[u] = set()
        removed[u] = True
        if u in boundary_next:
            nxt, prv = boundary_next.pop(u), boundary_prev.pop(u)
            if nxt == v:
                boundary_next[prv] = v
                boundary_prev[v] = prv
            else:
                boundary_next[v] = nxt
                boundary_prev[nxt] = v
        for w in neighbours(v) | {v}:
            version[w] += 1
        for w in neighbours(v) | {v}:
            push_edges(w)
    kept = np.array([v for v in range(n) if vertex_faces[v]], dtype=np.int64)
    renumber = -np.ones(n, dtype=np.int64)
    renumber[kept] = np.arange(len(kept))
    out = np.array([face_list[i] for i in range(len(face_list)) if alive[i]], dtype=np.int64)
    return kept, renumber[out]


# --- the import ------------------------------------------------------------------------


#: Zones of the inner surface that IctOptions.sliding can make slide on the bone.
SLIDING_ZONES = ("lip_backs", "jaw_body", "cheek_band", "cheek_upper")


#: The fibre model's passive curve scale as a fraction of σmax (p1 in
#: ``workers/include/physeme/material/fiber.h``).
PASSIVE_STRESS_FRACTION = 0.05


@dataclass(frozen=True)
class IctOptions:
    """Settings of the import (lengths in mm). Defaults: a model of ~26–30k tets.

    Tuned on the ICT expression shapes (see the project's notes): the template's
    muscles at 4× the generated face's peak stress (at 1× the smile's and the
    pucker's muscles saturate), the skin over the mandible's body free down to
    template y = −28 (it slides over the buccal fat and platysma in the smile), the
    lips' backs sliding on the teeth (free,
    they sink into the mouth when the corners are pulled and bulge back when the
    orbicularis squeezes them; held, they cannot follow the corners), the
    tissue nearly incompressible (κ ≈ 400 μ10, Poisson's ratio ≈ 0.496, soft tissue's
    measured range: a squeezed lip bulges out instead of losing volume; κ ≈ 40 μ10
    explained 0.015–0.045 less of the pucker, smile and stretch, ≈ 1200 μ10 no more),
    the cut rim in front of the ear held above the occlusal level (the parotid and
    masseteric fascia anchor the risorius and the cheek's fascia; holding it down to
    template y = −14 pins the lateral cheek and explained 0.05–0.09 less), and the ICT
    muscles (:data:`ICT_MUSCLES`) with their origins where the flesh is anchored.
    Freeing more of the flesh (the lips' backs beyond 10 mm from the slit, the cheek
    above template y = 10, the rim beyond |x| = 50) explained less of the smile and
    the stretch (the lips' backs: of the pucker too); softer tissue or stronger muscles
    did not help either (the saturated muscles are limited by where the flesh can go,
    not by their force; with the backs sliding, 3× the orbicularis' stress explained
    0.03 more of the pucker, still saturated). The inner surface rests on the bone
    as in the vestibule: the lips' backs, the mandible's body and the maxilla and
    zygoma above the free band slide on it and may leave it (one-sided supports on
    the bone's curvature), and the intraoral pressure pushes on the free surface
    between them; over the two-sided lips' backs alone that explained 0.03 more of
    the pucker, 0.175 more of cheekPuff_L and 0.026 more of the shapes not tuned on.
    (The lips alone one-sided: under 0.01 more of any shape.)"""

    #: Skin spacing at the lips and far from the mouth (it grows linearly between).
    lip_spacing_mm: float = 5.0
    far_spacing_mm: float = 11.0
    #: Distance from the mouth over which the spacing grows to far_spacing_mm.
    spacing_growth_mm: float = 45.0
    #: Markers: about this far apart (closer around the mouth: marker_lip_spacing_mm).
    marker_spacing_mm: float = 8.5
    marker_lip_spacing_mm: float = 6.0
    #: Laplacian smoothing steps that take the features off the skin before the offset.
    smoothing_steps: int = 60
    #: Thinnest flesh anywhere, mm.
    min_thickness_mm: float = 4.0
    #: How far the lips' inner edges part at the back of the slit (each lip), mm.
    mouth_opening_mm: float = 2.0
    #: Lowest template y of the free band between the jaws at the sides (the generated
    #: face: CHEEK_BAND[0] = −14).
    jaw_free_below_mm: float = -28.0
    #: Highest template y of that free band (the generated face: CHEEK_BAND[1] = 10);
    #: above it the cheek's inner surface is held by the maxilla and the zygoma.
    cheek_free_above_mm: float = CHEEK_BAND[1]
    #: The cut rim in that band is held by the skull above this template y (None: the
    #: whole band's rim is free): in front of the ear the parotid and masseteric fascia
    #: anchor the risorius and the lateral cheek's fascia.
    rim_held_above_mm: float | None = OCCLUSAL_Y
    #: The cut rim is free (not bone) where |template x| exceeds this: in front of the
    #: ears the skin slides over the parotid and the masseter.
    free_rim_beyond_mm: float = 1e9
    #: The lips' backs are held by the teeth within this template half-width of the
    #: midline (0: the whole back of the lips free, as in the generated face) ...
    lip_backing_half_width_mm: float = 20.0
    #: ... except within this distance (template y) of the slit.
    lip_backing_from_slit_mm: float = 4.0
    #: Zones of the inner surface where the flesh slides on the bone (never into it;
    #: away from it only with sliding_lift_off) instead of being held or free:
    #: "lip_backs" (the backs over the teeth, lip_backing_*), "jaw_body" (the mandible's
    #: body and the masseter below the free band), "cheek_band" (the free band between
    #: the jaws), "cheek_upper" (the maxilla and the zygoma above the band, up to
    #: cheek_slides_below_mm and in to cheek_upper_medial_mm). Measured at 27k tets,
    #: explained on the shapes the issue names (mouthSmile_L, mouthStretch_L,
    #: mouthPucker, jawOpen) | the mean over six others (cheekPuff_L, mouthFrown_L,
    #: mouthLowerDown_L, mouthPress_L, mouthUpperUp_L, jawLeft), two-sided flat
    #: supports: held backs 0.632 0.54 0.47 0.858 | 0.525; "lip_backs" 0.654 0.550 0.472
    #: 0.854 | 0.528; + "jaw_body" 0.651 0.603 0.447 0.859 | 0.515 (the stretch's lower
    #: cheek follows the corner, the others lose); + "cheek_band" 0.636 0.547 0.448
    #: 0.826 (the cheek between the jaws bulges and hollows); + "cheek_upper" 0.635
    #: 0.584 0.484 0.846; the cut rim's held walls sliding too: smile 0.595, stretch
    #: 0.509. With curved supports (the builder's default) and lift-off (below), as a
    #: vestibule: "lip_backs" + "jaw_body" + "cheek_upper" (the default) 0.637 0.565
    #: 0.496 0.856 | 0.554 (cheekPuff_L 0.463; one pressure for the whole mouth instead
    #: of one per half: 0.631 0.564 0.497 0.859 | 0.547, cheekPuff_L 0.445); with one
    #: pressure, + "cheek_band" 0.618 0.570 0.523 0.842 (cheekPuff_L 0.373); "lip_backs"
    #: alone, two-sided 0.624 0.560 0.471 0.860 | 0.523 (cheekPuff_L 0.291; the
    #: pressure's oral faces change the mesh). Meshes of the same spec built with other
    #: TetGen seeds spread by ±0.015 (smile 0.617-0.657 over six).
    sliding: tuple[str, ...] = ("lip_backs", "jaw_body", "cheek_upper")
    #: The sliding flesh may leave the bone (one-sided supports): it rests on the
    #: teeth and the bone as in the vestibule, where air (the intraoral pressure)
    #: lifts the cheeks and lips off, and the orbicularis' squeeze pushes the lips
    #: forward off the teeth instead of along them.
    sliding_lift_off: bool = True
    cheek_slides_below_mm: float = 40.0
    #: The "cheek_upper" zone reaches this close to the midline (template |x|; above the
    #: lips' backs): beside the nose the flesh over the canine fossa slides on the
    #: maxilla too (the upper vestibule reaches up under it, and the cheek's deep fat
    #: glides over the bone there), where it was held (30). The fits' errors of
    #: cheekPuff_L, mouthUpperUp_L and mouthPress_L gathered there. Measured at 27k tets
    #: with the fit's function tolerance of 1e-6 (smile, stretch, pucker | the six
    #: others: cheekPuff_L, mouthFrown_L, mouthLowerDown_L, mouthPress_L,
    #: mouthUpperUp_L, jawLeft; their mean): 30 0.812 0.804 0.802 | 0.736 0.858 0.821
    #: 0.701 0.773 0.896, 0.798; 10 (the default) 0.821 0.799 0.815 | 0.849 0.862 0.810
    #: 0.742 0.780 0.886, 0.822. On a second mesh of each (--tets 25000, the worker's
    #: function tolerance of 1e-3): 30 0.758 0.705 0.459 | 0.743 (the pucker stopped
    #: after 2 LM steps, see fit.py; the frown, 0.649, errs at the cut rim); 10 0.816
    #: 0.813 0.813 | 0.816. Other bounds, at 27k and 1e-3: 17.5 (the alae) 0.810 0.783
    #: 0.839 | 0.816; 0 (under the nose too) 0.788 0.790 0.814 | 0.816; 10 with the zone
    #: up to template y = 55 instead of 40 0.805 0.788 0.814 | 0.806 (mouthUpperUp_L
    #: 0.717); 10 with the chin sliding on the mandible too (the jaw_body zone to |x| =
    #: 10) | 0.802 (mouthFrown_L 0.807).
    cheek_upper_medial_mm: float = 10.0
    #: Each muscle of several fibres (the template's fans, ICT_MUSCLES') is driven as
    #: separate fascicles, one per fibre (:func:`fascicles`): a facial muscle is not one
    #: motor unit (branches of the facial nerve reach different parts of one muscle, and
    #: its parts contract apart, as the frontalis' medial and lateral parts do), and a
    #: fan's fibres pull along different lines. With three fibres per fan, 121 fibre
    #: actuators instead of 47, measured at 27k tets (smile, stretch, pucker, jawOpen |
    #: the six others' mean): one drive per muscle 0.706 0.713 0.722 0.896 | 0.675,
    #: mouthClose 0.425 (over jawOpen 0.493); by fascicle 0.759 0.769 0.751 0.913 | 0.761,
    #: mouthClose 0.431 (0.509). A linear estimate (each actuator's response at rest,
    #: bounded least squares) found it first: the fits without fascicles had reached
    #: its ceiling (six others 0.688), by fascicle it is 0.763, and no stiffer skin,
    #: finer mesh, held muscle origins or stronger muscles raised it by more than
    #: 0.02; splitting the orbicularis oris' segments into halves too: 0.006 more.
    fascicles: bool = True
    #: Fibres across each fan of the template (the generated face has FAN_FIBRES), each
    #: a fascicle of its own: the fits' residuals are not one missing motion shared by
    #: the shapes (their first principal component holds 30 % of it) but fine detail
    #: beside the mouth, which finer actuation reaches. Measured at 27k tets (smile,
    #: stretch, pucker, jawOpen | the six others' mean): 3 fibres (121 fibre actuators)
    #: 0.759 0.769 0.751 0.913 | 0.761; 5 (185) 0.812 0.803 0.781 0.924 | 0.797,
    #: mouthClose 0.433 (over jawOpen 0.519). With the later defaults (unpredicted
    #: trials, the mentalis at 2x; same mesh): 5 0.853 0.805 0.826 0.927 | 0.829
    #: (cheekPuff_L 0.850, mouthFrown_L 0.867, mouthLowerDown_L 0.825, mouthPress_L
    #: 0.762, mouthUpperUp_L 0.783, jawLeft 0.886); 7 (the default, capped as below;
    #: 237) 0.841 0.827 0.825 0.932 | 0.848 (0.861 0.890 0.846 0.784 0.798 0.909); 7
    #: for the mentalis and the incisivi too (241) 0.839 0.835 0.835 0.933 | 0.851,
    #: but the mentalis' middle fascicles hold one tet at 27k; the incisivi capped at
    #: 3: press 0.771, upperUp 0.798, pucker 0.825. Fascicles hold fewer tets as they
    #: multiply (at 27k the narrowest of 7 hold 1-2; at 20k and at the coarsest face,
    #: ~17k, some hold none of their own and the builder gives each the one tet nearest
    #: its fibre: eight and ten fascicles of one tet there) ...
    fan_fibres: int = 7
    #: ... and the muscles whose name starts with a key (the first matching key counts)
    #: carry at most this many: the brow's 3 (its mesh is coarse, 11 mm skin spacing: 5
    #: left a brow fascicle without a tet of its own at the coarsest face, ~17k tets), the
    #: narrow fans of the mentalis and the incisivi (4 and 3 mm across) 5, the depressor
    #: septi 1, the levator palpebrae 3 across the upper lid.
    fan_fibres_by_prefix: dict[str, int] = field(
        default_factory=lambda: {
            "corrugator": 3,
            "frontalis": 3,
            "procerus": 3,
            "mentalis": 5,
            "incisivus": 5,
            "depressor_septi": 1,
            "levator_palpebrae": 3,
        }
    )
    #: Muscles of one fibre whose name starts with a key (the first matching key
    #: counts) driven as this many fascicles along the fibre (:func:`split_along`,
    #: numbered from the fibre's start): each segment of the orbicularis oris in four
    #: (from the midline to the corner: the lip is not one motor unit, and a shape of one
    #: side presses or rolls one part of a lip), the orbicularis oculi's ring in two (from
    #: the lateral canthus: _1 over the upper lid, which lowers it as in a blink, _2
    #: under the lower, which lifts it and the cheek below as in a squint; one ring
    #: closed both lids at once and bulged them forward). Measured at 27k tets (fit-shape
    #: of the ten shapes, jawOpen, mouthPucker, mouthSmile_L, mouthStretch_L |
    #: cheekPuff_L, mouthFrown_L, mouthLowerDown_L, mouthPress_L, mouthUpperUp_L,
    #: jawLeft): unsplit 0.935 0.873 0.856 0.825 | 0.872 0.887 0.846 0.781 0.814 0.915,
    #: mean 0.860 (the six after the bar 0.853); the orbicularis oris in two 0.930
    #: 0.887 0.846 0.840 | 0.883 0.895 0.853 0.800 0.825 0.899, 0.866 (0.859); in three
    #: with the oculi in two 0.930 0.883 0.846 0.831 | 0.885 0.890 0.859 0.822 0.817
    #: 0.918, 0.868 (0.865); in four with the oculi in two 0.933 0.882 0.854 0.843 |
    #: 0.892 0.900 0.854 0.841 0.829 0.913, 0.874 (0.872).
    #: The upper lip's levators (the levator labii superioris and its alaeque nasi, one
    #: prefix) too, each fascicle in two (_1 from the origin under the orbit, _2 to the
    #: lip): ICT's mouthUpperUp_L lifts the cheek beside the nose and the nasolabial fold
    #: 5-8 mm with the lip, nearly as far as the lip itself, and a fascicle shortening
    #: evenly lifts the flesh half-way along it half as far as its end; the origin half
    #: alone gathers the malar flesh up under the orbit. With the fit's equilibria solved
    #: to 0.02 N, without | with (313 muscle actuators instead of 285): 0.940 0.884 0.861
    #: 0.834 | 0.895 0.901 0.866 0.839 0.830 0.917, mean 0.877 | 0.937 0.896 0.867 0.856
    #: | 0.889 0.901 0.866 0.852 0.841 0.918, 0.882 (the six 0.875 | 0.878); the ten
    #: fits took 1014 s instead of 805. Not kept: a second, wider ring of the orbicularis
    #: oculi (its orbital part, 24 x 18 mm about the eye, in two like the palpebral
    #: ring, as the cheek's raiser): 0.881, upperUp 0.842.
    #: The zygomatici (major and minor, one prefix) too: the smile and the upper lip's
    #: lift raise the malar cheek under the eye with the corner, and the origin halves
    #: bunch it there while the insertion halves draw the corner. Without | the major
    #: alone in two (327) | both (341): the ten as above 0.882 | 0.938 0.894 0.876 0.849
    #: | 0.898 0.910 0.866 0.852 0.849 0.921, 0.885 | 0.941 0.898 0.881 0.853 | 0.903
    #: 0.909 0.863 0.864 0.857 0.920, 0.889 (every one of the ten over 0.85; the six
    #: 0.886). Each split part is narrower than its fascicle: on the coarsest faces more
    #: of them hold the one tet the builder gives a part crowded out by its neighbours.
    parts_along_by_prefix: dict[str, int] = field(
        default_factory=lambda: {
            "orbicularis_oris": 4,
            "orbicularis_oculi": 2,
            "levator_labii_superioris": 2,
            "zygomaticus": 2,
        }
    )
    #: Peak isometric stress of every template muscle × this. A few fascicles sit on
    #: their top activation in the fits (the levators' and the risorius' in the smile
    #: and upperUp), but stronger muscles fit no better: measured at 27k tets with the
    #: zygomatici in two (the ten shapes as under parts_along_by_prefix), 4.0 | 6.0:
    #: jawOpen 0.941 | 0.945, pucker 0.898 | 0.901, smile 0.881 | 0.873, stretch 0.853 |
    #: 0.859, cheekPuff 0.903 | 0.895, frown 0.909 | 0.906, lowerDown 0.863 | 0.876,
    #: press 0.864 | 0.805.
    muscle_stress_scale: float = 4.0
    #: The passive fibre curve of every muscle at this × the template muscle's own
    #: (PASSIVE_STRESS_FRACTION of its σmax before muscle_stress_scale):
    #: muscle_stress_scale makes the muscles stronger, not stiffer in stretch. Measured
    #: at 27k tets with the lips' tone 0.4 (smile, stretch, pucker, jawOpen | the six
    #: others' mean): the curve scaled along (4.0, before) 0.703 0.693 0.716 0.878 |
    #: 0.678, mouthClose 0.355 (over jawOpen 0.441); 1.0 0.707 0.692 0.712 0.894 |
    #: 0.675, mouthClose 0.421 (0.499). With one tone of 0.2 for all: 4.0 0.694
    #: 0.662 0.722 0.872 | 0.676; 1.0 0.699 0.708 (the lips lengthen without the
    #: orbicularis' relaxation); with the lips' tone 0.3 (the default) 0.706 0.713
    #: 0.722 0.896 | 0.675.
    passive_stress_scale: float = 1.0
    #: Resting tone of every muscle of fibres (not the pressures): the neutral face is
    #: not a dead face, its muscles carry a resting drive (and its skin a resting
    #: tension) that the tissue's prestress balances at the neutral shape, so an
    #: expression may relax a muscle below it (activation in [−tone, 1 − tone]; see
    #: ``inverse/face_model.h``). The orbicularis oris and its incisivi carry the most
    #: (rest_tone_by_prefix): they hold the lips closed at rest. Measured at 27k tets
    #: with passive_stress_scale 4.0, explained (the table above's shapes | the mean
    #: over the six others), without
    #: tone 0.637 0.565 0.496 0.856 | 0.554 (mouthClose 0.245, over jawOpen 0.331);
    #: 0.1 for all 0.691 0.631 0.685 0.868 | 0.665; 0.2 0.694 0.662 0.722 0.872 |
    #: 0.676; 0.3 0.699 0.677 0.732 0.875 | 0.680; 0.2 with 0.4 for the orbicularis
    #: and the incisivi 0.703 0.693 0.716 0.878 | 0.678 (mouthClose
    #: 0.355, over jawOpen 0.441). A linear estimate (each muscle's response at rest,
    #: bounded least squares) explains as much with the activations held at ≥ 0 as
    #: these fits did without tone, and 0.07-0.2 more with relaxation down to −0.2:
    #: what the shapes lacked was relaxation, not force (the top bound changes
    #: nothing).
    rest_tone: float = 0.2
    #: Resting tones instead of rest_tone for muscles whose name starts with a key (the
    #: first matching key counts).
    rest_tone_by_prefix: dict[str, float] = field(
        default_factory=lambda: {"orbicularis_oris": 0.3, "incisivus": 0.3}
    )
    #: Further factors on muscle_stress_scale for muscles whose name starts with a key
    #: (the first matching key counts). The mentalis at 2x: ICT's mouthPress_L and
    #: mouthLowerDown_L move the chin's skin 3.5-4 mm up and down on the mandible, and at
    #: 1x its fascicles sit on their top (0.8) in the press and the smile while the chin
    #: lags (its template tube, 3 mm radius over a 4 mm fan, is thinner than the chin's
    #: cone of fibres). Measured at 27k tets with the fit's unpredicted trials, 1x | 2x:
    #: press 0.748 | 0.762, lowerDown 0.812 | 0.825, smile 0.838 | 0.853, upperUp 0.782 |
    #: 0.783, stretch 0.803 | 0.805, pucker 0.825 | 0.826, cheekPuff 0.848 | 0.850,
    #: frown 0.865 | 0.867, jawLeft 0.897 | 0.886; the six not tuned on 0.825 | 0.829.
    muscle_stress_by_prefix: dict[str, float] = field(default_factory=lambda: {"mentalis": 2.0})
    #: The ICT muscles (:data:`ICT_MUSCLES`) added to the template's 39.
    extra_muscles: tuple[str, ...] = tuple(ICT_MUSCLES)
    #: Peak intraoral pressure, Pa, of the pressure actuators on the left and the
    #: right half of the mouth's free inner surface (None: no actuators): the air
    #: that puffs the cheeks out.
    intraoral_pressure_pa: float | None = 10000.0
    #: How far the eye caps sit behind the lid margins, mm.
    eye_cap_depth_mm: float = 4.0
    materials: dict[str, Material] = field(
        default_factory=lambda: {
            "fat": Material(mu10_pa=2500.0, mu01_pa=1175.0, kappa_pa=1.0e6, density_kg_m3=1040.0),
            "muscle": Material(
                mu10_pa=3000.0, mu01_pa=1175.0, kappa_pa=1.2e6, density_kg_m3=1040.0
            ),
        }
    )


@dataclass(frozen=True)
class IctFace:
    """The imported face: the spec written and the geometry behind it (mm)."""

    spec: AnatomySpec
    vertices: FloatArray  # shell vertices: outer (skin + eye caps) then inner copies
    faces: IntArray
    regions: IntArray
    outer_count: int  # vertices [0, outer_count) are the outer surface
    ict_ids: IntArray  # per outer vertex: its ICT vertex id, −1 for eye-cap centres
    skin_faces: IntArray  # outer triangles (into vertices) labelled skin
    marker_ids: IntArray  # ICT vertex id of every marker, in spec order


MARKER_NAME = re.compile(r"^ict_(\d+)$")


def marker_name(vertex_id: int) -> str:
    """The name of the marker at an ICT vertex: ``ict_<id>``."""
    return f"ict_{vertex_id}"


def marker_vertex_ids(names: Sequence[str]) -> IntArray:
    """The ICT vertex ids of markers named by :func:`marker_name`.

    Raises:
        IctError: a name that is not ``ict_<id>`` (the model is not an ICT import).
    """
    out = []
    for name in names:
        match = MARKER_NAME.match(name)
        if match is None:
            raise IctError(
                f"marker {name!r} is not named ict_<vertex id>: the model was not imported "
                "from ICT-FaceKit (physeme model import-ict)"
            )
        out.append(int(match.group(1)))
    return np.array(out, dtype=np.int64)


def _cut_face(vertices: FloatArray, faces: IntArray, template_xy: FloatArray) -> IntArray:
    """Faces of the front of the face: inside the landmarks' face contour (0–16, closed
    above the forehead at the template's y = 112) widened by 4 mm, and in front of the
    ears (z > 35 mm), so the neck, the ears and the back of the head stay out."""
    from matplotlib.path import Path as Polygon

    contour = TEMPLATE_LANDMARKS[:17]
    outline = np.vstack([contour, [[contour[-1, 0], 112.0], [contour[0, 0], 112.0]]])
    x, y = outline[:, 0], outline[:, 1]
    counterclockwise = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0
    # matplotlib widens a counter-clockwise path for a positive radius.
    inside = Polygon(outline).contains_points(template_xy, radius=4.0 if counterclockwise else -4.0)
    keep = inside & (template_xy[:, 1] < 112.0) & (vertices[:, 2] > 35.0)
    keep &= ~_hidden_in_nose(vertices, faces, template_xy)
    selected = _clean_manifold(faces[keep[faces].all(axis=1)])
    # The cut runs along the ICT mesh's edges in steps; take off the teeth of the
    # saw (faces with two edges on the cut rim), a few rounds.
    for _ in range(4):
        rim = set(max(_boundary_loops(selected), key=lambda loop: len(list(loop))))
        directed = {
            (int(a), int(b))
            for f in selected
            for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))
        }
        on_rim = np.array(
            [
                sum(
                    (b, a) not in directed and a in rim and b in rim
                    for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))
                )
                for f in selected
            ]
        )
        if not (on_rim >= 2).any():
            break
        selected = _clean_manifold(selected[on_rim < 2])
    return selected


def _hidden_in_nose(
    vertices: FloatArray, faces: IntArray, template_xy: FloatArray
) -> npt.NDArray[np.bool_]:
    """Vertices inside the nostrils: around the nose, hidden from the front by the face
    itself (a ray toward +z from them meets the face again)."""
    x, y = template_xy[:, 0], template_xy[:, 1]
    region = (np.abs(x) < 24.0) & (y > 10.0) & (y < 45.0)
    candidates = np.flatnonzero(region)
    tri = faces[region[faces].any(axis=1)]
    a, b, c = (vertices[tri[:, k]] for k in range(3))
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    hidden = np.zeros(len(vertices), dtype=bool)
    usable = np.abs(den) > 1e-12
    for v in candidates:
        p = vertices[v]
        v2 = p[:2] - a[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
            t = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
        inside = usable & (s >= 0) & (t >= 0) & (s + t <= 1) & ~(tri == v).any(axis=1)
        z = a[:, 2] + s * (b[:, 2] - a[:, 2]) + t * (c[:, 2] - a[:, 2])
        hidden[v] = bool((inside & (z > p[2] + 0.5)).any())
    return hidden


def _lip_sides(vertices: FloatArray, loop: Sequence[int] | IntArray) -> FloatArray:
    """+1 for the mouth loop's upper-lip vertices, −1 for the lower lip's (the loop is
    split at its leftmost and rightmost vertices, the mouth corners)."""
    x = vertices[list(loop), 0]
    i, j = sorted((int(np.argmin(x)), int(np.argmax(x))))
    arc = np.zeros(len(loop), dtype=bool)
    arc[i : j + 1] = True
    y = vertices[list(loop), 1]
    upper = arc if y[arc].mean() > y[~arc].mean() else ~arc
    return np.where(upper, 1.0, -1.0)


def _spacing(template_xy: FloatArray, options: IctOptions) -> FloatArray:
    x, y = template_xy[:, 0], template_xy[:, 1]
    # Distance from the mouth's ellipse (the lips and their surroundings).
    r = np.sqrt((x / 32.0) ** 2 + (y / 14.0) ** 2)
    distance = np.clip(r - 1.0, 0.0, None) * 20.0
    t = np.clip(distance / options.spacing_growth_mm, 0.0, 1.0)
    return options.lip_spacing_mm + t * (options.far_spacing_mm - options.lip_spacing_mm)


def _smooth(
    vertices: FloatArray,
    faces: IntArray,
    steps: int,
    fixed: set[int],
    extra_edges: IntArray | None = None,
) -> FloatArray:
    """Laplacian smoothing (λ = 0.5) with the ``fixed`` vertices held; ``extra_edges``
    join vertices the faces do not (across the mouth)."""
    n = len(vertices)
    edges = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    if extra_edges is not None and len(extra_edges):
        edges = np.vstack([edges, extra_edges])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    from scipy.sparse import coo_matrix  # type: ignore[import-untyped]

    adjacency = coo_matrix(
        (
            np.ones(2 * len(edges)),
            (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]),
        ),
        shape=(n, n),
    ).tocsr()
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    free = np.ones(n, dtype=bool)
    free[list(fixed)] = False
    x = vertices.copy()
    for _ in range(steps):
        mean = adjacency @ x / degree[:, None]
        x[free] += 0.5 * (mean[free] - x[free])
    return x


TEETH_VERTICES = (17039, 21451)
JAW_OPEN_SHAPE = "jawOpen.obj"


def _hinge_from_teeth(
    neutral_mm: FloatArray, open_mm: FloatArray
) -> tuple[FloatArray, FloatArray, float] | None:
    """The ICT rig's jaw hinge: the rigid motion of the lower teeth from the neutral
    mesh to ``jawOpen`` (Kabsch), as (point on the axis, unit axis, angle in degrees);
    None if no teeth move or the motion is not a rotation about one axis."""
    first, end = TEETH_VERTICES
    moved = np.linalg.norm(open_mm[first:end] - neutral_mm[first:end], axis=1)
    if moved.max(initial=0.0) < 1.0:
        return None
    lower = np.arange(first, end)[moved > 0.5 * moved.max()]
    p, q = neutral_mm[lower], open_mm[lower]
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    d = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(vt.T @ u.T)))])
    rotation = vt.T @ d @ u.T
    translation = qc - rotation @ pc
    angle = math.degrees(math.acos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 2.0:
        return None
    w = np.array(
        [
            rotation[2, 1] - rotation[1, 2],
            rotation[0, 2] - rotation[2, 0],
            rotation[1, 0] - rotation[0, 1],
        ]
    )
    axis = w / np.linalg.norm(w)
    along = float(axis @ translation)
    if abs(along) > 1.0 or abs(axis[0]) < 0.95:
        return None
    point = np.linalg.lstsq(np.eye(3) - rotation, translation - along * axis, rcond=None)[0]
    point -= axis * float(axis @ point)  # the axis' point in the mid-sagittal plane
    return point, axis * np.sign(axis[0]), angle


def _jaw(face_mm: FloatArray, hinge: tuple[FloatArray, FloatArray, float] | None) -> Jaw:
    """The jaw: the ICT rig's hinge when the folder has jawOpen (the lower teeth's
    rotation; the condyles on it, 18 mm medial to the skin where the face contour meets
    the ear, landmarks 1 and 15); else an anatomical estimate, the condyles ~12 mm in
    front of the tragus and 5 mm below it. Opening −2…30°, condyle slides −1…8 mm
    forward (the condyles glide forward on wide openings)."""
    right, left = face_mm[LANDMARK_VERTICES[1]], face_mm[LANDMARK_VERTICES[15]]
    half = 0.5 * abs(left[0] - right[0]) - 18.0
    if hinge is not None:
        point, axis, _ = hinge
        y, z = float(point[1]), float(point[2])
        direction = tuple(float(c) for c in axis)
    else:
        y = 0.5 * (right[1] + left[1]) - 5.0
        z = 0.5 * (right[2] + left[2]) + 12.0
        direction = (1.0, 0.0, 0.0)
    return Jaw(
        tmj_axis_point=(0.0, y, z),
        tmj_axis_direction=direction,
        slide_direction=(0.0, -0.2, 0.98),
        condyle_left=(half, y, z),
        condyle_right=(-half, y, z),
        opening_range_deg=(-2.0, 30.0),
        slide_range_mm=(-1.0, 8.0),
    )


def _select_markers(positions: FloatArray, candidates: IntArray, spacing: FloatArray) -> IntArray:
    """Greedy Poisson-disk choice (in candidate order) with per-candidate spacing."""
    tree = cKDTree(positions[candidates])
    taken = np.zeros(len(candidates), dtype=bool)
    blocked = np.zeros(len(candidates), dtype=bool)
    for k in range(len(candidates)):
        if blocked[k]:
            continue
        taken[k] = True
        for j in tree.query_ball_point(positions[candidates[k]], r=spacing[k] * 0.999):
            blocked[j] = True
    return candidates[taken]


def _winding_numbers(vertices: FloatArray, faces: IntArray, points: FloatArray) -> FloatArray:
    """Generalized winding numbers of a closed surface about each point."""
    out = np.zeros(len(points))
    tri = vertices[faces]
    for start in range(0, len(points), 256):
        p = points[start : start + 256]
        a = tri[None, :, 0] - p[:, None]
        b = tri[None, :, 1] - p[:, None]
        c = tri[None, :, 2] - p[:, None]
        la, lb, lc = (np.linalg.norm(q, axis=2) for q in (a, b, c))
        det = np.einsum("ijk,ijk->ij", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ijk,ijk->ij", a, b) * lc
            + np.einsum("ijk,ijk->ij", b, c) * la
            + np.einsum("ijk,ijk->ij", c, a) * lb
        )
        out[start : start + 256] = (2.0 * np.arctan2(det, den)).sum(axis=1) / (4.0 * np.pi)
    return out


def build_ict_face(ict_dir: Path, out: Path, options: IctOptions | None = None) -> IctFace:
    """Reads ``ict_dir/generic_neutral_mesh.obj`` and writes the anatomy spec into ``out``.

    Raises:
        IctError: the folder lacks the neutral mesh or it is not ICT-FaceKit topology.
    """
    options = options or IctOptions()
    unknown = [zone for zone in options.sliding if zone not in SLIDING_ZONES]
    if unknown:
        raise IctError(f"no sliding zone {unknown[0]!r} (known: {', '.join(SLIDING_ZONES)})")
    mesh_path = ict_dir / NEUTRAL_MESH
    if not mesh_path.is_file():
        raise IctError(f"{ict_dir}: no {NEUTRAL_MESH} (not an ICT-FaceKit folder)")
    raw, polygons = read_obj(mesh_path)
    if len(raw) != ICT_VERTEX_COUNT:
        raise IctError(
            f"{mesh_path}: {len(raw)} vertices, expected {ICT_VERTEX_COUNT} (ICT-FaceKit topology)"
        )
    ict = raw * CM_TO_MM
    hinge = None
    if (ict_dir / JAW_OPEN_SHAPE).is_file():
        hinge = _hinge_from_teeth(ict, read_obj_vertices(ict_dir / JAW_OPEN_SHAPE))
    first, end = FACE_VERTICES
    face_polygons = [p for p in polygons if all(first <= v < end for v in p)]
    faces = _triangulate(ict, face_polygons)
    landmarks_xy = ict[list(LANDMARK_VERTICES), :2]
    warp = LandmarkWarp.fit(landmarks_xy)
    template_xy = np.zeros((len(ict), 2))
    template_xy[:end] = warp.to_template(ict[:end, :2])
    faces = _cut_face(ict, faces, template_xy)

    # Coarsen. The lip contour (mouth loop) keeps its shape within 0.3 mm, the cut rim
    # within 4 mm (it straightens), the eye loops within 1 mm.
    loops = _boundary_loops(faces)
    lip_contour = min(loops, key=lambda loop: float(np.linalg.norm(template_xy[loop].mean(axis=0))))
    tolerance = np.full(len(ict), 4.0)
    for loop in loops:
        centre = template_xy[loop].mean(axis=0)
        if loop is lip_contour:
            tolerance[loop] = 0.3
        elif abs(centre[1] - 58.0) < 15.0 and 15.0 < abs(centre[0]) < 50.0:
            tolerance[loop] = 1.0
    spacing = _spacing(template_xy, options)
    protected = set(LANDMARK_VERTICES)
    kept, coarse = coarsen(ict, faces, spacing, protected, tolerance)
    skin_xyz = ict[kept]
    skin_template = template_xy[kept]
    ict_ids = kept.copy()

    # Close the eyes (recessed caps) and the nostrils; find the mouth and the rim.
    loops = _boundary_loops(coarse)
    centres = np.array([skin_template[loop].mean(axis=0) for loop in loops])
    mouth = int(np.argmin(np.linalg.norm(centres, axis=1)))
    sizes = [len(loop) for loop in loops]
    rim = int(np.argmax(sizes))
    eyes = [k for k in range(len(loops)) if k not in (mouth, rim)]
    if mouth == rim or len(eyes) < 2:
        raise IctError(
            f"{mesh_path}: the cut face has {len(loops)} boundary loops; expected the rim, "
            "the mouth, two eyes and the nostrils"
        )
    normals = _vertex_normals(skin_xyz, coarse)
    points = [skin_xyz]
    templates = [skin_template]
    cap_faces = []
    n = len(skin_xyz)
    for k in eyes:
        loop = loops[k]
        normal = normals[loop].mean(axis=0)
        normal /= np.linalg.norm(normal)
        is_eye = abs(float(centres[k][1]) - 58.0) < 15.0
        recess = options.eye_cap_depth_mm if is_eye else 0.0
        centre = skin_xyz[loop].mean(axis=0) - recess * normal
        points.append(centre[None])
        templates.append(skin_template[loop].mean(axis=0)[None])
        # The loop runs in the faces' edge direction a→b; the cap traverses b→a.
        cap_faces += [(loop[(i + 1) % len(loop)], loop[i], n) for i in range(len(loop))]
        ict_ids = np.append(ict_ids, -1)
        n += 1
    outer = np.vstack(points)
    outer_template = np.vstack(templates)
    cap = np.array(cap_faces, dtype=np.int64)
    outer_faces = np.vstack([coarse, cap])
    outer_regions = np.r_[
        np.full(len(coarse), REGIONS.index("skin")), np.full(len(cap), REGIONS.index("cavity"))
    ]

    # Inner surface: every skin vertex moved in along the normal of the smoothed skin
    # (the face without its nose, lips and cheeks) to the tissue depth below it.
    rim_vertices = set(map(int, loops[rim]))
    mouth_loop = np.array(loops[mouth], dtype=np.int64)
    lip = _lip_sides(outer, mouth_loop)
    upper, lower = mouth_loop[lip > 0], mouth_loop[lip < 0]
    # Zip the mouth for the smoothing: each lip-edge vertex to the nearest one across.
    across = np.vstack(
        [
            np.column_stack([upper, lower[cKDTree(outer[lower]).query(outer[upper])[1]]]),
            np.column_stack([lower, upper[cKDTree(outer[upper]).query(outer[lower])[1]]]),
        ]
    )
    smooth = _smooth(outer, outer_faces, options.smoothing_steps, rim_vertices, across)
    smooth_normals = _vertex_normals(smooth, outer_faces)
    partner = dict(map(tuple, across.tolist()))
    zipped = smooth_normals.copy()
    for v, w in partner.items():
        zipped[v] = smooth_normals[v] + smooth_normals[w]
    smooth_normals = zipped / np.linalg.norm(zipped, axis=1, keepdims=True)
    depth = tissue_depth(outer_template[:, 0], outer_template[:, 1])
    inner = smooth - depth[:, None] * smooth_normals
    # At least min_thickness_mm of flesh under every skin vertex (the push is spread
    # over the neighbours so the inner surface stays smooth).
    thickness = np.einsum("ij,ij->i", outer - inner, smooth_normals)
    push = np.clip(options.min_thickness_mm - thickness, 0.0, None)
    push = np.maximum(push, _smooth(push[:, None], outer_faces, 6, set(), across)[:, 0])
    inner = _smooth(inner - push[:, None] * smooth_normals, outer_faces, 4, rim_vertices, across)
    # Behind the lips the slit opens into the mouth: the lips' inner edges part by
    # mouth_opening_mm each at the middle (less toward the corners), and the lips'
    # inner surfaces follow within 8 mm of the edge.
    sign = np.zeros(len(outer))
    sign[upper], sign[lower] = 1.0, -1.0
    to_edge = np.full(len(outer), np.inf)
    near = cKDTree(outer[mouth_loop])
    distance, nearest = near.query(outer)
    lips_region = distance < 8.0
    sign[lips_region & (sign == 0)] = lip[nearest[lips_region & (sign == 0)]]
    to_edge[lips_region] = distance[lips_region]
    corner = np.clip(np.abs(outer_template[:, 0]) / MOUTH_HALF_WIDTH, 0.0, 1.0)
    opening = options.mouth_opening_mm * np.sqrt(1.0 - corner**2)
    opening = np.maximum(opening, 0.4) * np.clip(1.0 - to_edge / 8.0, 0.0, 1.0)
    inner[:, 1] += sign * opening
    # Untangle the crowded surface behind the lips: relax it (harmonic, the lip
    # edges and everything farther than 16 mm from them held).
    held = set(range(len(outer))) - set(np.flatnonzero(distance < 16.0).tolist())
    inner = _smooth(inner, outer_faces, 80, held | set(mouth_loop.tolist()))

    n_outer = len(outer)
    vertices = np.vstack([outer, inner])
    inner_faces = outer_faces[:, ::-1] + n_outer
    centroid_xy = outer_template[outer_faces].mean(axis=1)
    inner_regions = _inner_regions(centroid_xy)
    # The skin over the mandible's body slides over it (buccal fat, platysma): the
    # free band between the jaws reaches options.jaw_free_below_mm down at the sides.
    x_c, y_c = centroid_xy[:, 0], centroid_xy[:, 1]
    sliding = (
        (np.abs(x_c) > 30.0)
        & (y_c > options.jaw_free_below_mm)
        & (y_c < options.cheek_free_above_mm)
    )
    inner_regions[sliding] = REGIONS.index("cavity")
    # The lips rest on the dental arches: their backs over the incisors and canines are
    # held (the upper lip by the maxilla, the lower by the mandible), all but a band
    # along the slit, where the lips part and roll, and the corners (modioli).
    lips_backs = behind_lips(x_c, y_c)
    backed = (
        (np.abs(x_c) < options.lip_backing_half_width_mm)
        & (np.abs(y_c) > options.lip_backing_from_slit_mm)
        & lips_backs
    )
    inner_regions[backed & (y_c > 0.0)] = REGIONS.index("bone_fixed")
    inner_regions[backed & (y_c < 0.0)] = REGIONS.index("bone_jaw")
    # Where the flesh slides on the bone instead of being held by it or free.
    on_skull = y_c > OCCLUSAL_Y
    zones = {
        "lip_backs": backed,
        "cheek_band": sliding,
        "jaw_body": (np.abs(x_c) > 30.0) & (y_c <= options.jaw_free_below_mm),
        "cheek_upper": (np.abs(x_c) > options.cheek_upper_medial_mm)
        & ~lips_backs
        & (y_c >= options.cheek_free_above_mm)
        & (y_c < options.cheek_slides_below_mm),
    }
    for zone in options.sliding:
        where = zones[zone]
        inner_regions[where & on_skull] = REGIONS.index("slide_fixed")
        inner_regions[where & ~on_skull] = REGIONS.index("slide_jaw")
    if options.intraoral_pressure_pa is not None:
        # The free inner surface faces the air in the mouth (the cheeks between the
        # jaws, the lips' backs along the slit and at the corners): the intraoral
        # pressure pushes on it.
        inner_regions[inner_regions == REGIONS.index("cavity")] = REGIONS.index("oral")
    wall_faces: list[tuple[int, int, int]] = []
    wall_regions: list[int] = []
    for k in (rim, mouth):
        loop = loops[k]
        for i in range(len(loop)):
            a, b = loop[i], loop[(i + 1) % len(loop)]
            wall_faces += [(b, a, a + n_outer), (b, a + n_outer, b + n_outer)]
            mid = 0.5 * (outer_template[a] + outer_template[b])
            lateral = abs(mid[0]) > options.free_rim_beyond_mm
            free_band = options.jaw_free_below_mm < mid[1] < options.cheek_free_above_mm
            rim_held = options.rim_held_above_mm
            if (
                k == rim
                and free_band
                and rim_held is not None
                and mid[1] > rim_held
                and not lateral
            ):
                region = REGIONS.index("bone_fixed")
            elif k == mouth or lateral or free_band:
                region = REGIONS.index("cavity")
            else:
                region = REGIONS.index("bone_fixed" if mid[1] > OCCLUSAL_Y else "bone_jaw")
            wall_regions += [region, region]
    all_faces = np.vstack([outer_faces, inner_faces, np.array(wall_faces, dtype=np.int64)])
    regions = np.r_[outer_regions, inner_regions, np.array(wall_regions, dtype=np.int64)]

    # Muscles: the template through the warp, each point between bone and skin.
    skin_tri = outer[coarse]
    skin_tri_inner = inner[coarse]

    def locate(x: float, y: float, d: float) -> FloatArray | None:
        fx, fy = warp.to_face(np.array([[x, y]]))[0]
        a, b, c = skin_tri[:, 0, :2], skin_tri[:, 1, :2], skin_tri[:, 2, :2]
        v0, v1 = b - a, c - a
        v2 = np.array([fx, fy]) - a
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
            t = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
        hit = (s >= 0.0) & (t >= 0.0) & (s + t <= 1.0) & np.isfinite(s)
        if not hit.any():
            return None
        bary = np.column_stack([1 - s - t, s, t])
        z = np.einsum("ij,ij->i", bary, skin_tri[:, :, 2])
        best = int(np.flatnonzero(hit)[np.argmax(z[hit])])
        w = bary[best]
        p_bone = w @ skin_tri_inner[best]
        result: FloatArray = p_bone + d * (w @ skin_tri[best] - p_bone)
        return result

    def place(x: float, y: float, d: float) -> Vec3:
        # Where the ray from the front meets the skin over a hollow (a nostril), the
        # straight path to the bone crosses air: take the nearest depth in the flesh.
        for step in (0.0, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3, 0.4, -0.4):
            p = np.array(place_at_depth(x, y, float(np.clip(d + step, 0.03, 0.97))))
            if abs(_winding_numbers(vertices, all_faces, p[None])[0]) > 0.5:
                return (float(p[0]), float(p[1]), float(p[2]))
        raise IctError(f"template point ({x:.1f}, {y:.1f}, {d:.2f}) is outside the imported flesh")

    def place_at_depth(x: float, y: float, d: float) -> Vec3:
        # A template point beyond the cut face (the masseter's and the frontalis'
        # outer fibres on a narrow face) moves toward the face's centre until it is
        # 2 mm inside.
        centre = np.array([0.0, 25.0])
        start = np.array([x, y])
        for k in range(60):
            q = centre + (start - centre) * (1.0 - 0.01 * k)
            p = locate(float(q[0]), float(q[1]), d)
            if p is not None:
                if k:
                    back = centre + (start - centre) * (
                        1.0 - 0.01 * k - 2.0 / max(float(np.linalg.norm(start - centre)), 1.0)
                    )
                    inside = locate(float(back[0]), float(back[1]), d)
                    p = p if inside is None else inside
                return (float(p[0]), float(p[1]), float(p[2]))
        raise IctError(f"template point ({x:.1f}, {y:.1f}) falls off the imported face")

    def by_prefix(name: str, table: Mapping[str, float], default: float) -> float:
        return next((v for prefix, v in table.items() if name.startswith(prefix)), default)

    def driven_muscles(fibred: list[Muscle]) -> list[Muscle]:
        if not options.fascicles:
            return fibred
        return [
            part
            for m in fascicles(fibred)
            for part in split_along(m, int(by_prefix(m.name, options.parts_along_by_prefix, 1)))
        ]

    def fan_fibres(name: str) -> int:
        cap = by_prefix(name, options.fan_fibres_by_prefix, options.fan_fibres)
        return int(min(options.fan_fibres, cap))

    def stress_scale(name: str) -> float:
        return options.muscle_stress_scale * by_prefix(name, options.muscle_stress_by_prefix, 1.0)

    muscle_set = [
        m.model_copy(
            update={
                "sigma_max_pa": m.sigma_max_pa * stress_scale(m.name),
                "rest_tone": by_prefix(m.name, options.rest_tone_by_prefix, options.rest_tone),
                "passive_stress_pa": PASSIVE_STRESS_FRACTION
                * m.sigma_max_pa
                * options.passive_stress_scale,
            }
        )
        for m in driven_muscles(
            [
                *muscles(place, fan_fibres),
                *ict_muscles(place, options.extra_muscles, fan_fibres),
            ]
        )
    ]
    fibre_points = np.array([p for m in muscle_set for f in m.fibers for p in f])
    winding = _winding_numbers(vertices, all_faces, fibre_points)
    outside = np.flatnonzero(np.abs(winding) < 0.5)
    if len(outside):
        raise IctError(
            f"{len(outside)} muscle fibre points fall outside the imported flesh "
            f"(first at {fibre_points[outside[0]].round(1).tolist()} mm)"
        )

    # Markers on skin vertices over the face (not on the eye caps or the cut rim).
    skin_vertices = np.unique(coarse)
    x, y = outer_template[skin_vertices, 0], outer_template[skin_vertices, 1]
    on_face = (x / 64.0) ** 2 + ((y - 28.0) / 80.0) ** 2 < 1.0
    candidates = skin_vertices[on_face & ~np.isin(skin_vertices, list(rim_vertices))]
    r = np.sqrt(
        (outer_template[candidates, 0] / 32.0) ** 2 + (outer_template[candidates, 1] / 14.0) ** 2
    )
    marker_spacing = np.where(r < 1.6, options.marker_lip_spacing_mm, options.marker_spacing_mm)
    order = np.argsort(ict_ids[candidates], kind="stable")
    chosen = _select_markers(outer, candidates[order], marker_spacing[order])
    chosen = chosen[np.argsort(ict_ids[chosen], kind="stable")]
    marker_ids = ict_ids[chosen]
    marker_list = [
        Marker(
            name=marker_name(int(i)),
            position=(float(outer[v, 0]), float(outer[v, 1]), float(outer[v, 2])),
            rigid=False,
        )
        for v, i in zip(chosen, marker_ids, strict=True)
    ]

    named = {
        "nasion": 27, "pronasale": 30, "subnasale": 33, "labrale_superius": 51,
        "stomion": 62, "labrale_inferius": 57, "menton": 8, "cheilion_l": 54,
        "cheilion_r": 48, "exocanthion_l": 45, "exocanthion_r": 36,
    }  # fmt: skip
    landmarks = {
        name: tuple(float(c) for c in ict[LANDMARK_VERTICES[k]]) for name, k in named.items()
    }
    spec = AnatomySpec(
        materials=dict(options.materials),
        default_material="fat",
        muscles=muscle_set,
        landmarks=landmarks,
        jaw=_jaw(ict, hinge),
        markers=marker_list,
        pressures=[]
        if options.intraoral_pressure_pa is None
        else [
            Pressure(name=name, max_pressure_pa=options.intraoral_pressure_pa, side=side)
            for name, side in INTRAORAL_PRESSURES.items()
        ],
        sliding_lift_off=options.sliding_lift_off,
    )
    write_spec(out, spec, vertices, all_faces, regions)
    (out / "ict.json").write_text(
        json.dumps(
            {
                "source": str(mesh_path),
                "skin_vertex_ict_ids": ict_ids.tolist(),
                "marker_ict_ids": marker_ids.tolist(),
                "units": "mm (ICT-FaceKit cm × 10)",
            }
        )
    )
    return IctFace(
        spec=spec,
        vertices=vertices,
        faces=all_faces,
        regions=regions,
        outer_count=n_outer,
        ict_ids=ict_ids,
        skin_faces=coarse,
        marker_ids=marker_ids,
    )


@dataclass(frozen=True)
class IctImport:
    """What :func:`import_ict` made."""

    spec_dir: Path
    bundle_dir: Path
    face: IctFace
    build: dict[str, object]  # physeme-model build's JSON summary
    preview: Path


def import_ict(
    ict_dir: Path,
    out: Path,
    target_tets: int = 30000,
    spec_dir: Path | None = None,
    force: bool = False,
    options: IctOptions | None = None,
) -> IctImport:
    """Imports the ICT-FaceKit head: the anatomy spec (default ``OUT-spec`` beside
    ``out``, with ``preview.png``) and the model bundle ``out`` (``physeme-model build``).

    Raises:
        IctError: unusable ICT folder; PhysemeError: the builder refused the spec.
    """
    import subprocess

    from physeme.model.render import render_views
    from physeme.settings import find_executable

    options = options or IctOptions()
    spec_dir = spec_dir or out.parent / f"{out.name}-spec"
    if spec_dir.resolve() == out.resolve():
        raise IctError(f"{out}: the spec and the bundle need different directories")
    face = build_ict_face(ict_dir, spec_dir, options)
    preview = render_views(
        spec_dir / "preview.png",
        face.vertices,
        face.faces[face.regions == REGIONS.index("skin")],
        _fibres_by_muscle(face.spec.muscles),
        np.array([m.position for m in face.spec.markers]),
        np.array([m.rigid for m in face.spec.markers]),
        title=f"ICT-FaceKit face (spec for ~{target_tets} tets)",
    )
    command = [
        str(find_executable("physeme-model")),
        "build",
        str(spec_dir),
        str(out),
        "--tets",
        str(target_tets),
        "--output",
        "json",
    ]
    if force:
        command.append("--force")
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        lines = result.stderr.strip().splitlines()
        message = lines[-1] if lines else f"physeme-model build failed ({result.returncode})"
        if "contains no tet centroid" in message and options.fascicles:
            # The usual cause: a coarse mesh under the fans' many narrow fascicles.
            message += (
                f"; at ~{target_tets} tets the fans' {options.fan_fibres} fibres are too "
                "narrow for the mesh: import with fewer (--fan-fibres) or more --tets"
            )
        raise PhysemeError(message)
    return IctImport(spec_dir, out, face, json.loads(result.stdout), preview)
