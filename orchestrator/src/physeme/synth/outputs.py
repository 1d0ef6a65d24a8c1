"""What a synthesis writes: meshes, an animated scene, displacement maps, plots, a report.

* **OBJ sequence** ``obj/frame_NNNN.obj``: the skin per frame (mm, world frame: the head
  motion applied), with the texture coordinates of the displacement maps;
* **USD** ``sequence.usda``: one ``UsdGeom.Mesh`` with time-sampled points at the
  signal's rate (``metersPerUnit`` = 0.001, y up), the same texture coordinates as the
  ``st`` primvar — opens in any USD viewer or DCC tool;
* **EXR displacement maps** ``exr/disp_NNNN.exr``: per frame the skin's displacement from
  rest in the head's frame, mm, channels R, G, B = x, y, z and A = coverage, over the
  cylindrical UV layout of :func:`cylindrical_uv` (float32, ZIP);
* **activation plot** ``activations.png``: the most active muscles and the jaw over time
  with the physemes' bodies, labels and blend regions (the reference's Figure 7);
* **contact sheet** ``contact_sheet.png``: rendered frames at the phones' midpoints.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
import OpenEXR

from physeme.model.render import VIEWS, draw_skin
from physeme.worker.simulate import SkinMesh

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def cylindrical_uv(rest_mm: FloatArray) -> FloatArray:
    """(V, 2) texture coordinates in [0, 1]²: angle about the vertical axis, and height.

    The face wraps around the head's vertical (y) axis through the skin's centroid
    (pushed back by half the depth, so the front of the face spans the middle of u);
    u is the angle from −x over the front to +x, v the height.
    """
    centre = rest_mm.mean(axis=0)
    depth = np.ptp(rest_mm[:, 2])
    axis_point = np.array([centre[0], 0.0, rest_mm[:, 2].min() + 0.25 * depth])
    relative = rest_mm - axis_point
    angle = np.arctan2(relative[:, 0], relative[:, 2])  # 0 = straight ahead (+z)
    u = (angle - angle.min()) / max(np.ptp(angle), 1e-12)
    v = (rest_mm[:, 1] - rest_mm[:, 1].min()) / max(np.ptp(rest_mm[:, 1]), 1e-12)
    return np.column_stack([u, v])


@dataclasses.dataclass(frozen=True)
class TexelMap:
    """Which skin point every covered texel shows: triangle vertices and barycentrics.

    Attributes:
        size: Texels per side.
        texels: (K,) flat indices (row-major, row 0 = top = v 1) of covered texels.
        vertices: (K, 3) skin vertex indices of the texel's triangle.
        weights: (K, 3) barycentric weights.
    """

    size: int
    texels: IntArray
    vertices: IntArray
    weights: FloatArray

    @staticmethod
    def rasterize(
        uv: FloatArray, triangles: IntArray, radius_mm: FloatArray, size: int
    ) -> TexelMap:
        """Rasterizes the triangles in UV space; where they overlap the outermost wins.

        Args:
            radius_mm: (V,) distance from the UV axis, the depth test (inner lips and
                folds lie inside the outer skin).
        """
        depth = np.full(size * size, -np.inf)
        vertices = np.zeros((size * size, 3), dtype=np.int64)
        weights = np.zeros((size * size, 3))
        pixel = uv * (size - 1)
        for tri in triangles:
            a, b, c = pixel[tri]
            lo = np.floor(np.minimum(np.minimum(a, b), c)).astype(int)
            hi = np.ceil(np.maximum(np.maximum(a, b), c)).astype(int)
            xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
            p = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
            m = np.array([b - a, c - a]).T
            det = np.linalg.det(m)
            if abs(det) < 1e-12:
                continue
            st = np.linalg.solve(m, (p - a).T).T
            w = np.column_stack([1 - st.sum(axis=1), st])
            inside = (w >= -1e-9).all(axis=1)
            if not inside.any():
                continue
            w, p = w[inside], p[inside].astype(int)
            flat = (size - 1 - p[:, 1]) * size + p[:, 0]
            r = w @ radius_mm[tri]
            better = r > depth[flat]
            flat, w, r = flat[better], w[better], r[better]
            depth[flat] = r
            vertices[flat] = tri
            weights[flat] = w
        covered = np.flatnonzero(np.isfinite(depth))
        return TexelMap(size, covered, vertices[covered], weights[covered])

    def image(self, values: FloatArray) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """((size, size, 3) interpolated per-vertex values, (size, size) coverage)."""
        flat = np.zeros((self.size * self.size, 3), dtype=np.float32)
        flat[self.texels] = np.einsum("kj,kjc->kc", self.weights, values[self.vertices])
        mask = np.zeros(self.size * self.size, dtype=np.float32)
        mask[self.texels] = 1.0
        return flat.reshape(self.size, self.size, 3), mask.reshape(self.size, self.size)


def uv_layout(skin: SkinMesh, size: int = 256) -> tuple[FloatArray, TexelMap]:
    """The skin's UVs and its texel map at ``size`` × ``size``."""
    uv = cylindrical_uv(skin.rest_mm)
    centre = skin.rest_mm.mean(axis=0)
    radius = np.hypot(skin.rest_mm[:, 0] - centre[0], skin.rest_mm[:, 2] - skin.rest_mm[:, 2].min())
    return uv, TexelMap.rasterize(uv, skin.triangles, radius, size)


def write_displacement_maps(
    folder: Path, texels: TexelMap, skin_mm: FloatArray, rest_mm: FloatArray
) -> list[Path]:
    """One EXR per frame: displacement from rest (head frame, mm) and coverage."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for index, frame in enumerate(skin_mm):
        rgb, alpha = texels.image(frame - rest_mm)
        path = folder / f"disp_{index:04d}.exr"
        OpenEXR.File(header, {"RGB": rgb, "A": alpha}).write(str(path))
        paths.append(path)
    return paths


def read_displacement_map(path: Path) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """((H, W, 3) displacement, (H, W) coverage) of a map written here."""
    pixels = OpenEXR.File(str(path)).channels()["RGBA"].pixels
    return pixels[:, :, :3], pixels[:, :, 3]


def write_obj_sequence(
    folder: Path, skin: SkinMesh, frames_mm: FloatArray, uv: FloatArray
) -> list[Path]:
    """One OBJ per frame (mm): ``v`` per skin vertex, ``vt`` the UVs, ``f v/vt``."""
    folder.mkdir(parents=True, exist_ok=True)
    faces = "\n".join("f " + " ".join(f"{i + 1}/{i + 1}" for i in tri) for tri in skin.triangles)
    texture = "\n".join(f"vt {u:.6f} {v:.6f}" for u, v in uv)
    paths = []
    for index, frame in enumerate(frames_mm):
        path = folder / f"frame_{index:04d}.obj"
        vertices = "\n".join(f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in frame)
        path.write_text(
            f"# physeme synthesized skin, frame {index}, millimetres\n"
            f"{vertices}\n{texture}\n{faces}\n"
        )
        paths.append(path)
    return paths


def read_obj_vertices(path: Path) -> FloatArray:
    """The ``v`` rows of an OBJ (for checks and tools)."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=float)


def write_usd(
    path: Path, skin: SkinMesh, frames_mm: FloatArray, rate_hz: float, uv: FloatArray
) -> Path:
    """An ASCII USD stage with the skin animated by time-sampled points."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    stage.SetTimeCodesPerSecond(rate_hz)
    stage.SetFramesPerSecond(rate_hz)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(0, len(frames_mm) - 1))
    root = UsdGeom.Xform.Define(stage, "/Face")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Face/Skin")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(skin.triangles)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(skin.triangles.ravel().tolist()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    points = mesh.CreatePointsAttr()
    for index, frame in enumerate(frames_mm):
        points.Set(Vt.Vec3fArray.FromNumpy(frame.astype(np.float32)), Usd.TimeCode(index))
    lo, hi = frames_mm.min(axis=(0, 1)), frames_mm.max(axis=(0, 1))
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
    )
    st.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    stage.GetRootLayer().Save()
    return path


@dataclasses.dataclass(frozen=True)
class PlotSlot:
    """One slot of the timeline as the plot shows it."""

    label: str
    start_s: float
    end_s: float
    source: str


def plot_activations(
    path: Path,
    times_s: FloatArray,
    activations: FloatArray,
    muscle_names: Sequence[str],
    jaw_opening_deg: FloatArray,
    slots: Sequence[PlotSlot],
    weights: FloatArray,
    title: str = "",
    top: int = 8,
) -> Path:
    """Activation curves with physeme boundaries and blend regions (like Figure 7).

    Args:
        weights: (slots, N) blend weights; a region where two slots both weigh is shaded.
        top: How many of the most active muscles to draw.
    """
    order = np.argsort(-activations.max(axis=0))[:top]
    fig, (ax, jaw_ax) = plt.subplots(
        2, 1, figsize=(11, 6.5), dpi=110, sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    blending = (weights > 1e-3).sum(axis=0) > 1
    for a in (ax, jaw_ax):
        a.fill_between(
            times_s,
            0,
            1,
            where=blending,
            color="0.85",
            step="mid",
            transform=a.get_xaxis_transform(),
            label="blend",
        )
        for slot in slots:
            a.axvline(slot.start_s, color="0.5", lw=0.6, ls=":")
    for k in order:
        ax.plot(times_s, activations[:, k], lw=1.6, label=muscle_names[k])
    for slot in slots:
        ax.text(
            (slot.start_s + slot.end_s) / 2,
            1.02,
            slot.label,
            ha="center",
            va="bottom",
            fontsize=9,
            transform=ax.get_xaxis_transform(),
        )
    ax.set_ylabel("activation")
    ax.set_ylim(0, max(0.05, float(activations.max()) * 1.1))
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    ax.set_title(title, pad=18)
    jaw_ax.plot(times_s, jaw_opening_deg, color="k", lw=1.4)
    jaw_ax.set_ylabel("jaw opening (°)")
    jaw_ax.set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def contact_sheet(
    path: Path,
    skin: SkinMesh,
    frames_mm: FloatArray,
    picks: Sequence[tuple[int, str]],
    title: str = "",
    columns: int = 6,
    crop_below_mm: float | None = None,
) -> Path:
    """Rendered frames in a grid, front view, one caption per frame.

    Args:
        frames_mm: (F, V, 3) in the head's frame (so the face stays put in every cell).
        picks: (frame index, caption) per cell.
        crop_below_mm: Show only the skin at or below this height (the mouth region).
    """
    rows = max(1, -(-len(picks) // columns))
    fig, axes = plt.subplots(rows, columns, figsize=(2.3 * columns, 2.6 * rows), dpi=110)
    axes = np.atleast_1d(axes).ravel()
    rest = skin.rest_mm @ VIEWS["front"].T
    keep = skin.triangles
    if crop_below_mm is not None:
        keep = skin.triangles[(rest[skin.triangles][:, :, 1] <= crop_below_mm).all(axis=1)]
    used = np.unique(keep)
    lo, hi = rest[used].min(axis=0), rest[used].max(axis=0)
    for ax in axes:
        ax.set_axis_off()
    for ax, (frame, caption) in zip(axes, picks, strict=False):
        draw_skin(ax, frames_mm[frame], keep, "front")
        ax.set_xlim(lo[0] - 3, hi[0] + 3)
        ax.set_ylim(lo[1] - 8, hi[1] + 3)
        ax.set_aspect("equal")
        ax.set_title(caption, fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
