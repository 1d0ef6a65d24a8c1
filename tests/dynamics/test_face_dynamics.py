"""Dynamics and contact on the generated face, through the worker.

These run the real physeme-worker on the coarsest generated face (~22k tets):
a damped face settles to the quasistatic equilibrium; lips pressed together
interpenetrate without contact and not with it; a stick pushed between the
lips parts them and no skin vertex ends up inside it.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from physeme.model.bundle import ModelBundle
from physeme.worker.forward import (
    Contact,
    Dynamics,
    ForwardMode,
    RigidObject,
    build_forward_request,
    pose,
    run_forward,
)
from physeme.worker.process import WorkerProcess

FloatArray = npt.NDArray[np.float64]


def _activation(face: ModelBundle, frames: int, levels: dict[str, float]) -> FloatArray:
    a = np.zeros((frames, len(face.muscle_names)))
    for i, name in enumerate(face.muscle_names):
        for prefix, level in levels.items():
            if name.startswith(prefix):
                a[:, i] = level
    return a


def test_damped_face_settles_to_the_quasistatic_equilibrium(
    face_worker: WorkerProcess, small_face: ModelBundle
) -> None:
    frames = 16
    a = _activation(
        small_face, frames, {"orbicularis_oris": 0.4, "zygomaticus_major": 0.4}
    )
    a[:4] *= np.linspace(0.25, 1.0, 4)[:, None]  # Ramp over 4 frames, then hold.
    jaw = np.zeros((frames, 3))
    statics = run_forward(face_worker, build_forward_request(a[-1:], jaw[-1:]))
    damped = run_forward(
        face_worker,
        build_forward_request(
            a,
            jaw,
            mode=ForwardMode.BACKWARD_EULER,
            frame_rate_hz=50.0,
            dynamics=Dynamics(substeps=1, rayleigh_mass_per_s=40.0),
        ),
    )
    assert damped.failed_frames == 0
    motion = np.linalg.norm(
        statics.markers_m[0] - small_face.marker_positions_m(), axis=1
    ).max()
    assert motion > 1e-3  # The gesture moves the markers by more than 1 mm ...
    gap = np.linalg.norm(damped.markers_m - statics.markers_m[0], axis=2).max(axis=1)
    assert gap[-1] < 0.01 * motion  # ... and the damped face ends within 1 % of it,
    assert gap[-1] < gap[6]  # approaching it.
    assert damped.kinetic_energy_j[-1] < 0.01 * damped.kinetic_energy_j.max()


def _slit_pairs(face: ModelBundle) -> list[tuple[int, int]]:
    """Skin node pairs facing each other across the mouth slit (upper, lower)."""
    nodes = face.nodes_m
    skin = np.unique(face.skin_triangles)
    pairs = []
    for upper in skin:
        x, y, z = nodes[upper]
        if not (0.0005 < y < 0.0015 and abs(x) < 0.02):
            continue
        mirror = np.linalg.norm(nodes[skin] - np.array([x, -y, z]), axis=1)
        lower = skin[np.argmin(mirror)]
        if mirror.min() < 5e-4:
            pairs.append((int(upper), int(lower)))
    return pairs


def _lip_vertices(face: ModelBundle) -> list[int]:
    """Skin vertices of the lips away from the mouth corners.

    Within two surface edge rings of a corner (|x| > ~13 mm on this coarse face)
    upper and lower lip are one surface and self contact is off there (contact.h,
    exclusion_rings).
    """
    nodes = face.nodes_m
    skin = np.unique(face.skin_triangles)
    return [
        int(v) for v in skin if abs(nodes[v, 0]) < 0.013 and abs(nodes[v, 1]) < 0.008
    ]


def _depth_inside_flesh(face: ModelBundle, x: FloatArray, vertices: list[int]) -> float:
    """Deepest a vertex lies inside a deformed tet it is not a node of (m, ≥ 0).

    For a vertex inside a tet, its depth there is the distance to the nearest
    of that tet's faces (barycentric coordinate × height); 0 when it is inside
    none. An independent check of interpenetration: no contact code involved.
    """
    tets = face.tets
    centre = face.nodes_m[tets].mean(axis=1)
    near = tets[(np.abs(centre[:, 0]) < 0.03) & (np.abs(centre[:, 1]) < 0.02)]
    p = x[near]  # K × 4 × 3
    edges = np.transpose(p[:, 1:] - p[:, :1], (0, 2, 1))
    inverse = np.linalg.inv(edges)
    volume6 = np.abs(np.linalg.det(edges))
    faces = [(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)]  # opposite node i
    area2 = np.stack(
        [
            np.linalg.norm(np.cross(p[:, j] - p[:, i], p[:, k] - p[:, i]), axis=1)
            for i, j, k in faces
        ],
        axis=1,
    )
    height = volume6[:, None] / area2
    worst = 0.0
    for v in vertices:
        lam = np.einsum("kij,kj->ki", inverse, x[v] - p[:, 0])
        bary = np.column_stack([1 - lam.sum(axis=1), lam])
        foreign = ~(near == v).any(axis=1)
        inside = foreign & (bary.min(axis=1) > 0)
        if inside.any():
            worst = max(worst, float((bary[inside] * height[inside]).min(axis=1).max()))
    return worst


def _lip_press(face: ModelBundle, frames: int = 3) -> tuple[FloatArray, FloatArray]:
    """(activations, jaw) of lips pressed together: orbicularis oris and mentalis
    ramped to 1 while the jaw closes past rest."""
    a = _activation(face, frames, {"orbicularis_oris": 1.0, "mentalis": 1.0})
    a *= np.linspace(1 / 3, 1.0, frames)[:, None]
    jaw = np.zeros((frames, 3))
    jaw[:, 0] = np.linspace(-0.01, -0.03, frames)
    return a, jaw


def test_lips_pressed_together_interpenetrate_only_without_contact(
    face_worker: WorkerProcess, small_face: ModelBundle
) -> None:
    lips = _lip_vertices(small_face)
    a, jaw = _lip_press(small_face)

    def depth(contact: Contact | None) -> tuple[float, float]:
        result = run_forward(
            face_worker,
            build_forward_request(a, jaw, contact=contact, include_nodes=True),
        )
        assert result.failed_frames == 0
        assert result.nodes_m is not None
        return _depth_inside_flesh(small_face, result.nodes_m[-1], lips), float(
            result.max_penetration_m[-1]
        )

    without, _ = depth(None)
    with_contact, reported = depth(Contact(teeth=False))
    assert without > 3e-4, (
        f"pressed this hard, lips without contact pass into each other ({without * 1e3:.2f} mm)"
    )
    # Tolerance 0.2 mm: the penalty leaves ~0.1 mm at these pressures.
    assert with_contact < 2e-4, (
        f"with contact a lip vertex is {with_contact * 1e3:.2f} mm inside flesh"
    )
    assert reported < 2e-4


def _capsule(
    radius: float, length: float, segments: int = 16, rings: int = 4
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """A closed stick along +z: a hemisphere centred at the origin, a cylinder to z = length."""
    vertices = [np.array([0.0, 0.0, -radius])]
    for r in range(1, rings + 1):
        polar = np.pi / 2 * (1 - r / rings)  # From the tip towards the equator.
        for s in range(segments):
            phi = 2 * np.pi * s / segments
            vertices.append(
                np.array(
                    [
                        radius * np.cos(polar) * np.cos(phi),
                        radius * np.cos(polar) * np.sin(phi),
                        -radius * np.sin(polar),
                    ]
                )
            )
    for s in range(segments):
        phi = 2 * np.pi * s / segments
        vertices.append(np.array([radius * np.cos(phi), radius * np.sin(phi), length]))
    vertices.append(np.array([0.0, 0.0, length]))
    triangles = []

    def ring(r: int, s: int) -> int:
        return 1 + (r - 1) * segments + s % segments

    for s in range(segments):
        triangles.append((0, ring(1, s + 1), ring(1, s)))
    for r in range(1, rings + 1):  # rings + 1 is the back rim of the cylinder
        for s in range(segments):
            a, b = ring(r, s), ring(r, s + 1)
            c, d = ring(r + 1, s + 1), ring(r + 1, s)
            triangles += [(a, b, c), (a, c, d)]
    back = len(vertices) - 1
    for s in range(segments):
        triangles.append((back, ring(rings + 1, s), ring(rings + 1, s + 1)))
    return np.array(vertices), np.array(triangles, dtype=np.int64)


def test_a_stick_between_the_lips_parts_them_and_is_not_passed_through(
    face_worker: WorkerProcess, small_face: ModelBundle
) -> None:
    radius = 0.0025
    vertices, triangles = _capsule(radius, 0.05)
    front = max(small_face.nodes_m[u, 2] for u, _ in _slit_pairs(small_face))
    frames = 10
    tip = np.linspace(front + radius + 0.001, front - 0.006, frames)
    stick = RigidObject(
        name="stick",
        vertices_m=vertices,
        triangles=triangles,
        poses=np.stack([pose([0.0, 0.0, z]) for z in tip]),
    )
    a = np.zeros((frames, len(small_face.muscle_names)))
    result = run_forward(
        face_worker,
        build_forward_request(
            a,
            np.zeros((frames, 3)),
            mode=ForwardMode.BACKWARD_EULER,
            frame_rate_hz=50.0,
            dynamics=Dynamics(substeps=2),
            contact=Contact(teeth=False),
            objects=[stick],
        ),
    )
    assert result.failed_frames == 0
    # Independent check: distance of every skin vertex to the stick's axis segment.
    skin = result.skin_m[-1]
    rel = skin - np.array([0.0, 0.0, tip[-1]])
    along = np.clip(rel[:, 2], 0.0, 0.05)
    depth = radius - np.linalg.norm(
        rel - np.column_stack([np.zeros_like(along)] * 2 + [along]), axis=1
    )
    assert depth.max() < 3e-4, (
        f"a skin vertex is {depth.max() * 1e3:.2f} mm inside the stick"
    )
    row = {int(n): i for i, n in enumerate(result.skin_nodes)}
    upper, lower = min(
        _slit_pairs(small_face), key=lambda p: abs(small_face.nodes_m[p[0], 0])
    )
    parted = (skin[row[upper], 1] - skin[row[lower], 1]) - (
        small_face.nodes_m[upper, 1] - small_face.nodes_m[lower, 1]
    )
    assert parted > 1e-3, "the stick opens the lips by more than 1 mm"
    assert result.active_contacts[-1] > 0
