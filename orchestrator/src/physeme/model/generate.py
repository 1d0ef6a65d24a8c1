"""The generated face: an anatomically proportioned flesh volume with 39 muscles.

The face is a thick shell between a skin height field and a bone height field
over the (x, y) plane, with a mouth slit through it. Axes (millimetres): x to
the subject's left, y up, z forward out of the face; the stomion (mouth centre)
is at x = y = 0. Proportions follow adult soft-tissue anthropometry (DESIGN
§3b): nasion–menton 120, subnasale–menton 70, mouth width 50, upper lip 22,
lower lip 20, alar width 35, bizygomatic 135; soft-tissue depths from forensic
tables (forehead 5, nasion 6, upper lip 12, lower lip 13, chin 11, cheek 7,
buccal 20). Muscles run from bone (origin, near the inner surface) to skin or
lip (insertion) as in anatomy atlases. Everything is deterministic for a given
seed and resolution.

Region labels of the surface: the outer surface is ``skin``; the inner surface
is ``cavity`` behind the lips and in a band between the jaws at the cheeks
(free flesh), ``bone_fixed`` above it (maxilla, cranium) and ``bone_jaw``
below it (mandible); the cut rim of the face follows the same split, so the
fixed and the jaw-driven interfaces are always separated by free flesh; the
mouth slit's walls are ``cavity``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from physeme.model.spec import (
    REGIONS,
    AnatomySpec,
    Jaw,
    Marker,
    Material,
    Muscle,
    Vec3,
    write_spec,
)

FloatArray = npt.NDArray[np.float64]

X_HALF_WIDTH = 68.0  # half the bizygomatic width, mm
Y_BOTTOM = -54.0  # below the menton (−50)
Y_TOP = 110.0  # upper forehead
MOUTH_HALF_WIDTH = 25.0  # cheilion at x = ±25
OCCLUSAL_Y = -3.0  # maxilla above, mandible below
CHEEK_BAND = (-14.0, 10.0)  # free flesh between the jaws (y range, mm)
MARKER_SPACING_MM = 8.5


def _gauss(x: FloatArray, y: FloatArray, cx: float, cy: float, sx: float, sy: float) -> FloatArray:
    return np.exp(-0.5 * ((x - cx) / sx) ** 2 - 0.5 * ((y - cy) / sy) ** 2)


def _bilateral(
    x: FloatArray, y: FloatArray, cx: float, cy: float, sx: float, sy: float
) -> FloatArray:
    return _gauss(x, y, cx, cy, sx, sy) + _gauss(x, y, -cx, cy, sx, sy)


def bone_height(x: FloatArray, y: FloatArray) -> FloatArray:
    """z of the bone interface (cranium, maxilla, mandible), mm."""
    base = 92.0 * np.sqrt(np.clip(1.0 - (x / 82.0) ** 2 - ((y - 25.0) / 150.0) ** 2, 0.02, None))
    orbits = -9.0 * _bilateral(x, y, 32.0, 58.0, 11.0, 9.0)
    brow = 3.0 * _gauss(x, y, 0.0, 76.0, 30.0, 5.0)
    zygoma = 4.0 * _bilateral(x, y, 48.0, 36.0, 12.0, 8.0)
    alveolar = 6.0 * _gauss(x, y, 0.0, 0.0, 24.0, 16.0)  # the dental arches
    chin = 5.0 * _gauss(x, y, 0.0, -40.0, 14.0, 9.0)
    return base + orbits + brow + zygoma + alveolar + chin


def tissue_depth(x: FloatArray, y: FloatArray) -> FloatArray:
    """Soft-tissue depth over bone, mm, before the nose, lips and cheeks are added."""
    forehead = -2.0 / (1.0 + np.exp(-(y - 62.0) / 4.0))  # 7 → 5 above the brows
    upper_lip = 5.0 * _gauss(x, y, 0.0, 12.0, 18.0, 8.0)  # → 12
    lower_lip = 6.0 * _gauss(x, y, 0.0, -10.0, 18.0, 8.0)  # → 13
    chin = 4.0 * _gauss(x, y, 0.0, -38.0, 16.0, 8.0)  # → 11
    buccal = 13.0 * _bilateral(x, y, 50.0, -4.0, 9.0, 9.0)  # → 20 between the jaws
    gonion = 5.0 * _bilateral(x, y, 60.0, -40.0, 10.0, 10.0)  # → 12
    return 7.0 + forehead + upper_lip + lower_lip + chin + buccal + gonion


def soft_features(x: FloatArray, y: FloatArray) -> FloatArray:
    """Nose, lips, cheeks and sulci that the flesh forms over the bone, mm."""
    ridge = np.interp(y, [18.0, 23.0, 30.0, 36.0, 50.0, 66.0, 76.0], [0, 3, 17, 18, 10, 5, 0])
    width = np.interp(y, [20.0, 30.0, 50.0, 74.0], [10.0, 8.5, 6.0, 5.0])
    nose = ridge * np.exp(-0.5 * (x / width) ** 2)
    alae = 6.0 * _bilateral(x, y, 15.0, 26.0, 5.0, 4.5)
    lips = 6.0 * _gauss(x, y, 0.0, 8.0, 19.0, 5.5) + 6.0 * _gauss(x, y, 0.0, -9.0, 18.0, 5.5)
    sulcus = -3.0 * _gauss(x, y, 0.0, -22.0, 16.0, 4.0)
    cheeks = 5.0 * _bilateral(x, y, 42.0, 18.0, 14.0, 14.0)
    eyelids = 5.0 * _bilateral(x, y, 32.0, 58.0, 10.0, 7.0)
    return nose + alae + lips + sulcus + cheeks + eyelids


def skin_height(x: FloatArray, y: FloatArray) -> FloatArray:
    """z of the skin, mm."""
    return bone_height(x, y) + tissue_depth(x, y) + soft_features(x, y)


def point_in_flesh(x: float, y: float, depth: float) -> Vec3:
    """A point at fractional depth (0 = bone, 1 = skin) under (x, y)."""
    xs, ys = np.array([x]), np.array([y])
    z_bone = float(bone_height(xs, ys)[0])
    z_skin = float(skin_height(xs, ys)[0])
    return (x, y, z_bone + depth * (z_skin - z_bone))


@dataclass(frozen=True)
class Surface:
    """The closed surface of the flesh volume."""

    vertices: FloatArray  # V × 3, mm
    faces: npt.NDArray[np.int64]  # F × 3, counter-clockwise seen from outside
    regions: npt.NDArray[np.int64]  # F indices into REGIONS


MOUTH_GAP_MM = 1.2  # half the lips' parting at the midline
# The cut rim's corners are rounded with these radii (mm), clear of every
# muscle's fibres (the masseter's and platysma's come within 16 mm of the lower
# corners). Larger radii measured no better: 16/25 mm gave 0.8% of the tets
# above the quality bound at 30k tets, 12/12 mm 0.3%.
CORNER_RADII_MM = {"bottom": 12.0, "top": 12.0}


def _mouth_gap(x: FloatArray, gap: float) -> FloatArray:
    inside = np.abs(x) < MOUTH_HALF_WIDTH
    return np.where(inside, gap * np.sqrt(np.clip(1 - (x / MOUTH_HALF_WIDTH) ** 2, 0, 1)), 0.0)


def _axis(breaks: list[float], spacing_mm: float) -> FloatArray:
    """Nodes from breaks[0] to breaks[-1] through every break, evenly spaced
    (about ``spacing_mm``) between consecutive breaks."""
    parts = [np.array([breaks[0]])]
    for a, b in itertools.pairwise(breaks):
        cells = max(1, round((b - a) / spacing_mm))
        parts.append(np.linspace(a, b, cells + 1)[1:])
    return np.concatenate(parts)


def _round_corners(plane: FloatArray) -> FloatArray:
    """Maps the corner squares of the rectangular cut rim onto quarter disks.

    At the rectangle's corners two rim walls meet over the steeply receding
    sides of the head, an input angle far below what quality tets can fill;
    rounding them leaves a smooth rim. Inside a corner square of side R
    (CORNER_RADII_MM), the point at (a, b) from the disk's centre moves to
    (a, b)·max(a, b)/|(a, b)|, so the grid stays a grid and nothing outside the
    squares moves."""
    out = plane.copy()
    for sx in (-1.0, 1.0):
        for edge, sy, radius in (
            (Y_BOTTOM, -1.0, CORNER_RADII_MM["bottom"]),
            (Y_TOP, 1.0, CORNER_RADII_MM["top"]),
        ):
            centre = np.array([sx * (X_HALF_WIDTH - radius), edge - sy * radius])
            local = (plane - centre) * [sx, sy]
            inside = (local[:, 0] > 0) & (local[:, 1] > 0)
            v = local[inside]
            scale = v.max(axis=1) / np.linalg.norm(v, axis=1)
            out[inside] = centre + v * scale[:, None] * [sx, sy]
    return out


def build_surface(spacing_mm: float) -> Surface:
    """Triangulates the shell: skin, bone, rim and mouth walls, one closed manifold.

    The (x, y) domain is the rectangle [−68, 68] × [−54, 110] mm with rounded
    corners, whatever the spacing: a structured grid, evenly spaced (about
    ``spacing_mm``, any value) between the breaks x = ±25 (the mouth corners),
    x = ±68 and y = −54, 0 (the mouth), 110. The grid nodes strictly inside the
    mouth on the row y = 0 are doubled (an upper-lip and a lower-lip copy,
    opened by the lips' parting) so the mouth is a slit through the whole
    thickness.
    """
    if not spacing_mm > 0:
        raise ValueError(f"spacing_mm must be > 0, got {spacing_mm}")
    xs = _axis([-X_HALF_WIDTH, -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH, X_HALF_WIDTH], spacing_mm)
    if len([x for x in xs if abs(x) < MOUTH_HALF_WIDTH - 1e-9]) == 0:
        xs = np.sort(np.concatenate([xs, [0.0]]))  # the slit needs a node between the corners
    ys = _axis([Y_BOTTOM, 0.0, Y_TOP], spacing_mm)
    j_mouth = int(np.argmin(np.abs(ys)))
    gap = MOUTH_GAP_MM

    # Planar vertices: grid nodes, then lower-lip copies of the slit nodes.
    grid_x, grid_y = np.meshgrid(xs, ys, indexing="xy")  # rows = y
    index = np.arange(grid_x.size).reshape(grid_x.shape)
    px: list[float] = [float(v) for v in grid_x.ravel()]
    py: list[float] = [float(v) for v in grid_y.ravel()]
    slit_columns = [i for i, x in enumerate(xs) if abs(x) < MOUTH_HALF_WIDTH - 1e-9]
    lower_copy: dict[int, int] = {}
    for i in slit_columns:
        upper = index[j_mouth, i]
        offset = float(_mouth_gap(np.array([xs[i]]), gap)[0])
        py[upper] = offset
        lower_copy[i] = len(px)
        px.append(float(xs[i]))
        py.append(-offset)
    plane = _round_corners(np.column_stack([px, py]))

    def node(j: int, i: int, below_slit: bool) -> int:
        if j == j_mouth and below_slit and i in lower_copy:
            return lower_copy[i]
        return int(index[j, i])

    triangles: list[tuple[int, int, int]] = []
    for j in range(len(ys) - 1):
        below = j + 1 == j_mouth  # this cell's top edge lies on the slit row
        for i in range(len(xs) - 1):
            a = node(j, i, False)
            b = node(j, i + 1, False)
            c = node(j + 1, i + 1, below)
            d = node(j + 1, i, below)
            # Mirror-symmetric diagonals keep the mesh symmetric about x = 0.
            if (xs[i] + xs[i + 1]) < 0:
                triangles += [(a, b, c), (a, c, d)]
            else:
                triangles += [(a, b, d), (b, c, d)]
    tri = np.array(triangles, dtype=np.int64)

    n = len(plane)
    z_out = skin_height(plane[:, 0], plane[:, 1])
    z_in = bone_height(plane[:, 0], plane[:, 1])
    vertices = np.vstack([np.column_stack([plane, z_out]), np.column_stack([plane, z_in])]).astype(
        np.float64
    )

    faces: list[npt.NDArray[np.int64]] = [tri, tri[:, ::-1] + n]
    inner_centroid = plane[tri].mean(axis=1)
    regions = [np.zeros(len(tri), dtype=np.int64), _inner_regions(inner_centroid)]

    # Rim and mouth walls: every boundary edge of the planar triangulation,
    # directed as the outer surface traverses it, gets a quad to the inner copy.
    edges: dict[tuple[int, int], int] = {}
    for a, b, c in tri:
        for e in ((a, b), (b, c), (c, a)):
            edges[e] = edges.get(e, 0) + 1
    boundary = [(a, b) for (a, b) in edges if (b, a) not in edges]
    wall_faces = []
    wall_regions = []
    for a, b in boundary:
        # Outer surface has edge a→b; the wall must traverse it b→a.
        wall_faces += [(b, a, a + n), (b, a + n, b + n)]
        mid = 0.5 * (plane[a] + plane[b])
        on_mouth = abs(mid[1]) < 2 * gap + 1e-9 and abs(mid[0]) < MOUTH_HALF_WIDTH
        in_cheek_band = CHEEK_BAND[0] < mid[1] < CHEEK_BAND[1]
        if on_mouth or in_cheek_band:
            region = REGIONS.index("cavity")
        else:
            region = REGIONS.index("bone_fixed" if mid[1] > OCCLUSAL_Y else "bone_jaw")
        wall_regions += [region, region]
    faces.append(np.array(wall_faces, dtype=np.int64))
    regions.append(np.array(wall_regions, dtype=np.int64))
    return Surface(vertices, np.vstack(faces), np.concatenate(regions))


def behind_lips(x: FloatArray, y: FloatArray) -> npt.NDArray[np.bool_]:
    """Where (template x, y) the inner surface lies behind the lips: an ellipse about
    the mouth, to the corners and 20 mm above and below the slit."""
    result: npt.NDArray[np.bool_] = (x / 34.0) ** 2 + ((y + 1.0) / 20.0) ** 2 < 1.0
    return result


def _inner_regions(centroid_xy: FloatArray) -> npt.NDArray[np.int64]:
    x, y = centroid_xy[:, 0], centroid_xy[:, 1]
    # The cheeks between the jaws are free flesh all the way to the face's cut
    # rim, so the fixed maxilla and the moving mandible never share an edge.
    between_jaws = (np.abs(x) > 30.0) & (y > CHEEK_BAND[0]) & (y < CHEEK_BAND[1])
    cavity = behind_lips(x, y) | between_jaws
    upper = y > OCCLUSAL_Y
    region = np.where(upper, REGIONS.index("bone_fixed"), REGIONS.index("bone_jaw"))
    return np.where(cavity, REGIONS.index("cavity"), region).astype(np.int64)


# --- muscles -------------------------------------------------------------------


#: Where a template point (x, y, depth) of the generated face's frame lies in a
#: face: (x, y) in the generated face's plane (mm, stomion at the origin), depth
#: 0 at the bone interface and 1 at the skin. The generated face itself uses
#: :func:`point_in_flesh`; another face (an imported head) maps the plane onto
#: itself through its landmarks.
Placement = Callable[[float, float, float], Vec3]


def _line(
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    samples: int = 10,
    place: Placement = point_in_flesh,
) -> list[Vec3]:
    """A fibre from (x, y, depth) to (x, y, depth), following the flesh between them."""
    out: list[Vec3] = []
    for t in np.linspace(0.0, 1.0, samples):
        x, y, d = (s + t * (e - s) for s, e in zip(start, end, strict=True))
        out.append(place(float(x), float(y), float(d)))
    return out


#: Fibres across each fan of the muscle template (the generated face's).
FAN_FIBRES = 3


def template_fan_fibres(name: str) -> int:
    """The fibres across the fan of muscle ``name`` in the template: FAN_FIBRES."""
    return FAN_FIBRES


def _fan(
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    spread_mm: float,
    count: int = FAN_FIBRES,
    place: Placement = point_in_flesh,
) -> list[list[Vec3]]:
    """Parallel fibres offset perpendicular to the muscle's line in the (x, y) plane."""
    dx, dy = end[0] - start[0], end[1] - start[1]
    length = math.hypot(dx, dy)
    nx, ny = -dy / length, dx / length
    fibers = []
    for k in np.linspace(-1.0, 1.0, count) if count > 1 else [0.0]:
        o = float(k) * spread_mm / 2
        fibers.append(
            _line(
                (start[0] + o * nx, start[1] + o * ny, start[2]),
                (end[0] + o * nx, end[1] + o * ny, end[2]),
                place=place,
            )
        )
    return fibers


def _curve(
    x: FloatArray, y: FloatArray, depth: float, place: Placement = point_in_flesh
) -> list[Vec3]:
    """A fibre through the (x, y) points at a constant fractional depth."""
    return [place(float(a), float(b), depth) for a, b in zip(x, y, strict=True)]


SIDES: tuple[tuple[Literal["left", "right"], float], ...] = (("left", 1.0), ("right", -1.0))


def muscles(
    place: Placement = point_in_flesh, fan_fibres: Callable[[str], int] = template_fan_fibres
) -> list[Muscle]:
    """The 39 muscles of the muscle template (15 bilateral pairs, 8 orbicularis oris
    segments, procerus), origin → insertion in (x, y, depth) with depth 0 at bone.

    The template is written in the generated face's frame; ``place`` puts each
    template point into a face (default: the generated face itself), so every face
    model built by the project carries the same muscles with the same names.
    ``fan_fibres(name)``: the fibres across the fan of the muscle ``name`` (without its
    side), FAN_FIBRES by default (a finer mesh can carry more, each driven apart)."""
    out: list[Muscle] = []
    # (name, origin (x, y, depth), insertion, radius mm, fan spread mm) for the left side.
    pairs: list[
        tuple[str, tuple[float, float, float], tuple[float, float, float], float, float]
    ] = [
        ("zygomaticus_major", (52, 30, 0.15), (26.5, 1, 0.55), 3.5, 5),
        ("zygomaticus_minor", (40, 35, 0.15), (15, 8, 0.6), 2.8, 4),
        ("levator_labii_superioris", (24, 44, 0.2), (10, 9, 0.6), 3.0, 7),
        ("levator_labii_superioris_alaeque_nasi", (11, 58, 0.2), (12, 14, 0.6), 2.5, 4),
        ("levator_anguli_oris", (21, 26, 0.1), (25, 3, 0.45), 2.8, 4),
        ("risorius", (62, 2, 0.5), (26.5, 0, 0.55), 2.5, 5),
        ("buccinator", (58, -3, 0.3), (26.5, -0.5, 0.35), 4.0, 8),
        ("depressor_anguli_oris", (38, -46, 0.2), (26, -2, 0.55), 3.0, 8),
        ("depressor_labii_inferioris", (18, -40, 0.2), (10, -8, 0.6), 3.0, 7),
        ("mentalis", (6, -21, 0.15), (7, -40, 0.7), 3.0, 4),
        ("platysma", (46, -47, 0.4), (30, -18, 0.55), 3.5, 12),
        ("masseter", (62, 32, 0.2), (60, -42, 0.3), 4.5, 10),
        ("frontalis", (26, 106, 0.3), (26, 78, 0.5), 3.0, 22),
        ("corrugator", (8, 77, 0.2), (28, 82, 0.55), 2.5, 4),
    ]
    for name, origin, insertion, radius, spread in pairs:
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
    angle = np.linspace(0.0, 2.0 * np.pi, 24)
    for side, sign in SIDES:
        ring = _curve(sign * (32.0 + 16.0 * np.cos(angle)), 58.0 + 11.0 * np.sin(angle), 0.5, place)
        out.append(
            Muscle(name=f"orbicularis_oculi_{side[0]}", side=side, radius_mm=3.0, fibers=[ring])
        )
    # Orbicularis oris: marginal (near the red lip) and peripheral segments,
    # upper/lower × left/right, each from the midline to the modiolus.
    for layer, offset, depth in (("marginal", 4.5, 0.45), ("peripheral", 9.5, 0.35)):
        for lip, ysign in (("upper", 1.0), ("lower", -1.0)):
            for side, sign in SIDES:
                t = np.linspace(0.0, 1.0, 12)
                fiber = _curve(
                    sign * t * (MOUTH_HALF_WIDTH + 1.5),
                    ysign * (offset * (1 - 0.55 * t**2) + 0.8),
                    depth,
                    place,
                )
                out.append(
                    Muscle(
                        name=f"orbicularis_oris_{layer}_{lip}_{side[0]}",
                        side=side,
                        radius_mm=2.6 if layer == "marginal" else 3.0,
                        fibers=[fiber],
                    )
                )
    out.append(
        Muscle(
            name="procerus",
            side="center",
            radius_mm=3.0,
            fibers=_fan((0, 66, 0.3), (0, 86, 0.5), 6, fan_fibres("procerus"), place=place),
        )
    )
    return out


# --- markers and landmarks ------------------------------------------------------


def markers(seed: int) -> list[Marker]:
    """About 250 skin markers 8.5 mm apart (8–10 mm on the slopes) on a jittered hexagonal pattern."""
    rng = np.random.default_rng(seed)
    out: list[Marker] = []
    row = 0
    y = Y_BOTTOM + 5.0
    while y < Y_TOP - 4.0:
        shift = 0.5 * MARKER_SPACING_MM if row % 2 else 0.0
        x = -X_HALF_WIDTH + 5.0 + shift
        while x < X_HALF_WIDTH - 5.0:
            jx, jy = rng.uniform(-0.8, 0.8, size=2)
            px, py = x + jx, y + jy
            on_face = (px / 64.0) ** 2 + ((py - 28.0) / 80.0) ** 2 < 1.0
            on_mouth = abs(py) < 3.0 and abs(px) < MOUTH_HALF_WIDTH + 1.0
            if on_face and not on_mouth:
                pz = float(skin_height(np.array([px]), np.array([py]))[0])
                rigid = (
                    (py > 84.0)
                    or (abs(px) > 50.0 and py > 42.0)
                    or (abs(px) < 6.0 and 58.0 < py < 72.0)
                )
                out.append(Marker(name=f"m{len(out) + 1:03d}", position=(px, py, pz), rigid=rigid))
            x += MARKER_SPACING_MM
        y += MARKER_SPACING_MM * math.sqrt(3) / 2
        row += 1
    return out


def landmarks() -> dict[str, Vec3]:
    def skin(x: float, y: float) -> Vec3:
        return (x, y, float(skin_height(np.array([x]), np.array([y]))[0]))

    return {
        "nasion": skin(0, 70),
        "pronasale": skin(0, 32),
        "subnasale": skin(0, 22),
        "labrale_superius": skin(0, 7),
        "stomion": skin(0, 0),
        "labrale_inferius": skin(0, -8),
        "sublabiale": skin(0, -22),
        "pogonion": skin(0, -38),
        "menton": skin(0, -50),
        "cheilion_l": skin(MOUTH_HALF_WIDTH, 0),
        "cheilion_r": skin(-MOUTH_HALF_WIDTH, 0),
        "alare_l": skin(17.5, 26),
        "alare_r": skin(-17.5, 26),
        "glabella": skin(0, 78),
    }


# The surface spacing follows the tets' own size at the target, h ≈ c·(V/N)^(1/3)
# (V ≈ 230 cm³, the flesh volume), so the surface is resolved about as finely as
# the volume. The count itself is the builder's: with its facet merging
# (physeme-model build --facet-angle) the surface no longer forces tets, the
# face alone needs ~5k at quality 1.5, and the volume bound supplies the rest.
_FLESH_VOLUME_MM3 = 230_000.0
_SPACING_PER_TET_SIZE = 3.1
MIN_SPACING_MM = 2.0
MAX_SPACING_MM = 10.0


def surface_spacing_for(target_tets: int) -> float:
    """Grid spacing (mm) of the skin and bone surfaces for a model of about
    ``target_tets`` tets: about three mean tet sizes, clipped to 2–10 mm
    (≈ 10 mm at 10k tets, 6 mm at 30k, 2 mm from ~1M on)."""
    if target_tets <= 0:
        raise ValueError(f"target_tets must be > 0, got {target_tets}")
    size = (_FLESH_VOLUME_MM3 / float(target_tets)) ** (1.0 / 3.0)
    return float(np.clip(_SPACING_PER_TET_SIZE * size, MIN_SPACING_MM, MAX_SPACING_MM))


def generate_face(out: Path, target_tets: int = 30000, seed: int = 0) -> AnatomySpec:
    """Writes the generated face's anatomy spec into ``out`` and returns it."""
    surface = build_surface(surface_spacing_for(target_tets))
    spec = AnatomySpec(
        materials={
            "fat": Material(mu10_pa=2500.0, mu01_pa=1175.0, kappa_pa=25000.0),
            "muscle": Material(mu10_pa=3000.0, mu01_pa=1175.0, kappa_pa=30000.0),
        },
        default_material="fat",
        muscles=muscles(),
        landmarks=landmarks(),
        jaw=Jaw(
            # The TMJs sit in front of the ears, ~85 mm behind the face's front.
            tmj_axis_point=(0.0, 26.0, 8.0),
            tmj_axis_direction=(1.0, 0.0, 0.0),
            slide_direction=(0.0, -0.2, 0.98),
            condyle_left=(50.0, 26.0, 8.0),
            condyle_right=(-50.0, 26.0, 8.0),
        ),
        markers=markers(seed),
    )
    write_spec(out, spec, surface.vertices, surface.faces, surface.regions)
    return spec
