"""The anatomy spec: a directory with ``anatomy.json`` and a labelled ``surface.obj``.

This mirrors the format documented in
``workers/include/physeme/model/anatomy_spec.h`` (read by ``physeme-model
build``). Lengths in millimetres, stresses in pascals.

``surface.obj`` is a closed, manifold triangle surface of the flesh volume whose
faces are grouped by region: ``g skin``, ``g bone_fixed`` (cranium/maxilla
interface, fixed), ``g bone_jaw`` (mandible interface, moves with the jaw) and
``g cavity`` (mouth and inner lips, free).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, Field

Vec3 = tuple[float, float, float]
Region = Literal["skin", "bone_fixed", "bone_jaw", "cavity", "slide_fixed", "slide_jaw", "oral"]
#: Regions of the flesh's surface, in the builder's codes: skin; held by the skull
#: (bone_fixed) or the mandible (bone_jaw); free (cavity); sliding on the skull
#: (slide_fixed) or the mandible (slide_jaw): the flesh moves along the bone there,
#: never into it and away from it only with sliding_lift_off (the lips over the
#: teeth, the cheek over the masseter); free and facing the air in the mouth (oral): the spec's pressures
#: push on it.
REGIONS: tuple[Region, ...] = (
    "skin",
    "bone_fixed",
    "bone_jaw",
    "cavity",
    "slide_fixed",
    "slide_jaw",
    "oral",
)


# Names of the driven parts of a muscle (a fan's fascicles, a sphincter segment's
# parts, as the ICT import drives them), and back to the whole muscle.
def fascicle_name(muscle: str, side: str, number: int) -> str:
    """The name of fascicle ``number`` (1, 2, …) of ``muscle``: the number before the
    side's suffix, ``zygomaticus_major_l`` → ``zygomaticus_major_2_l``, so the side
    stays last and a prefix of the muscle's name is a prefix of its fascicles'."""
    suffix = {"left": "_l", "right": "_r"}.get(side, "")
    base = muscle.removesuffix(suffix) if suffix else muscle
    return f"{base}_{number}{suffix}"


FASCICLE_NAME = re.compile(r"^(.*)_\d+(_[lr])?$")


def enclosing_names(name: str) -> list[str]:
    """A driven part's name and the names of what encloses it, the side kept, the whole
    muscle last (:func:`fascicle_name` read backwards, one number at a time):
    ``zygomaticus_major_3_1_l`` (part 1 along fascicle 3) → ``[zygomaticus_major_3_1_l,
    zygomaticus_major_3_l, zygomaticus_major_l]``; a whole muscle's is ``[name]``."""
    names = [name]
    while match := FASCICLE_NAME.match(names[-1]):
        names.append("".join(g or "" for g in match.groups()))
    return names


def muscle_of(name: str) -> str:
    """The muscle a driven fascicle or part belongs to, its side kept:
    ``zygomaticus_major_3_l`` → ``zygomaticus_major_l``, ``zygomaticus_major_3_1_l`` →
    ``zygomaticus_major_l``, ``procerus_2`` → ``procerus``; a name without a number is a
    whole muscle."""
    return enclosing_names(name)[-1]


def base_name(muscle: str) -> str:
    """A muscle's name without its side: ``risorius_l`` → ``risorius`` (the bilateral
    pair's name; a midline muscle's name is its own)."""
    return muscle[:-2] if muscle.endswith(("_l", "_r")) else muscle


class Material(BaseModel):
    """Uncoupled Mooney–Rivlin tissue parameters of one region."""

    mu10_pa: float = Field(2500.0, gt=0, description="Mooney–Rivlin μ10 (C10), Pa.")
    mu01_pa: float = Field(1175.0, ge=0, description="Mooney–Rivlin μ01 (C01), Pa.")
    kappa_pa: float = Field(25000.0, gt=0, description="Bulk modulus κ, Pa (≥ 10 μ10).")
    density_kg_m3: float = Field(1040.0, gt=0, description="Tissue density, kg/m³.")


class Muscle(BaseModel):
    """One muscle: fibre polylines through the flesh and a tube radius around them."""

    name: str
    side: Literal["left", "right", "center"]
    material: str = "muscle"
    radius_mm: float = Field(gt=0)
    sigma_max_pa: float = Field(3.0e5, gt=0, description="Peak isometric fibre stress, Pa.")
    rest_tone: float = Field(
        0.0,
        ge=0,
        lt=1,
        description="Resting tone: the drive the muscle carries in the neutral face, "
        "balanced there by the tissue's prestress; its activation (a change from the rest "
        "state) lies in [−rest_tone, 1 − rest_tone], so it may relax below its tone.",
    )
    passive_stress_pa: float = Field(
        0.0,
        ge=0,
        description="Scale of the passive force–length curve, Pa: a stretched fibre's "
        "passive stress is passive_stress_pa·(e^(6.6 ε) − 1); 0: 0.05 sigma_max_pa.",
    )
    fibers: list[list[Vec3]] = Field(min_length=1, description="Polylines, origin → insertion.")


class Pressure(BaseModel):
    """A pressure actuator: the air in the mouth pushing on the oral surface (an
    activation like a muscle's, after the muscles; at 1 the pressure is the peak)."""

    name: str
    max_pressure_pa: float = Field(gt=0, description="Pressure at activation 1, Pa.")
    #: The oral surface's x > 0 half (left), x < 0 half (right) or all of it: air in
    #: one buccal vestibule or in the whole mouth.
    side: Literal["left", "right", "center"] = "center"


class Jaw(BaseModel):
    """The mandible's kinematics: rotation about the TMJ axis and condyle slides."""

    tmj_axis_point: Vec3
    tmj_axis_direction: Vec3
    slide_direction: Vec3
    condyle_left: Vec3
    condyle_right: Vec3
    opening_range_deg: tuple[float, float] = (-2.0, 28.0)
    slide_range_mm: tuple[float, float] = (-1.0, 6.0)


class Marker(BaseModel):
    name: str
    position: Vec3
    rigid: bool = False


class AnatomySpec(BaseModel):
    """Everything in ``anatomy.json`` (the surface lives in its own OBJ file)."""

    format: Literal["physeme-anatomy"] = "physeme-anatomy"
    version: Literal[1] = 1
    units: Literal["mm"] = "mm"
    surface: str = "surface.obj"
    materials: dict[str, Material]
    default_material: str
    muscles: list[Muscle]
    landmarks: dict[str, Vec3]
    jaw: Jaw
    markers: list[Marker]
    extra_bones: list[str] = Field(default_factory=list)
    pressures: list[Pressure] = Field(default_factory=list)
    #: The flesh on the slide_* faces may leave the bone (one-sided supports).
    sliding_lift_off: bool = False


def write_spec(
    out: Path,
    spec: AnatomySpec,
    vertices: npt.NDArray[np.float64],
    faces: npt.NDArray[np.int64],
    regions: npt.NDArray[np.int64],
) -> None:
    """Writes ``anatomy.json`` and the region-grouped ``surface.obj`` into ``out``.

    Args:
        vertices: V × 3 float64, millimetres.
        faces: F × 3 int, 0-based, counter-clockwise seen from outside the flesh.
        regions: F int indices into :data:`REGIONS`.
    """
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# Physeme anatomy surface (mm); faces grouped by region"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    for region_index, region in enumerate(REGIONS):
        selected = faces[regions == region_index]
        if len(selected) == 0:
            continue
        lines.append(f"g {region}")
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in selected]
    (out / spec.surface).write_text("\n".join(lines) + "\n")
    (out / "anatomy.json").write_text(json.dumps(spec.model_dump(mode="json"), indent=1))
