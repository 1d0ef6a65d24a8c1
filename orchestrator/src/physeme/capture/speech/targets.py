"""Articulatory targets: each phone's muscle activations, jaw pose and dominance.

A target is what the face does at the centre of a phone if nothing else interfered; the
Cohen–Massaro blend of :mod:`~physeme.capture.speech.coarticulation` makes speech out of
them. Targets follow DESIGN §3b, per phone class:

* **bilabial** ``p b m``: lips closed and compressed — marginal orbicularis oris upper
  and lower, mentalis; jaw nearly closed (1–1.5°); ``m`` compresses less than ``p b``.
  Very high dominance of the closure muscles (α = 10) and short widths, so the closure
  is reached at the phone's centre whatever the neighbours;
* **labiodental** ``f v``: lower lip to the upper teeth — lower marginal orbicularis,
  mentalis, upper lip slightly raised, depressor labii inferioris held relaxed (target 0
  with high dominance); jaw 3°;
* **rounded** ``w uw uh ow ao oy r``: peripheral orbicularis oris (protrusion), corners
  held in (spreaders at 0 with high dominance); jaw by vowel height;
* **post-alveolar** ``sh zh ch jh``: protrusion with a small opening (2.5–3°);
* **spread** ``iy ih ey s z`` (and ``y``): risorius, zygomaticus major, buccinator,
  levator anguli oris; small opening. ``s z`` hold the jaw firmly nearly closed (teeth
  together) but have low lip dominance, so lip rounding of a neighbour spreads over
  them, as it does in speech (*soon*);
* **open** ``aa ae ah aw ay``: jaw opening by vowel height (10–15°), depressor labii
  inferioris, depressor anguli oris, platysma; ``aw`` ends rounded, ``ay`` spread;
* **the rest** (``t d n l k g ng hh th dh y er eh``): jaw by the tongue's needs (4–9°),
  small lip targets with low dominance, so the lips follow the vowels around them;
* **pause** ``pau``: the neutral face — all activations 0, jaw at rest — which is the
  model's rest state, so a take starts and ends on the neutral frame.

Jaw: opening angle about the TMJ axis in degrees (positive opens), left and right condyle
slides in millimetres along the model's slide direction; the condyles translate forward
as the mouth opens wide (:data:`SLIDE_MM_PER_DEG` of opening, both sides alike).

Dominance (Cohen & Massaro 1993): ``D(τ) = α exp(−θ |τ|^c)``, τ = time from the phone's
centre in seconds, θ = θ_rise for τ < 0 (anticipation) and θ_decay for τ ≥ 0
(carry-over), θ = w^−c for a width ``w`` in seconds. α is per channel (muscle or jaw
parameter), set per group of muscles, so a phone can dominate the lips and not the jaw.

Every target is bilaterally symmetric: a muscle's ``_l`` and ``_r`` have the same value.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Final

import numpy as np
import numpy.typing as npt

from physeme.align.phones import Phone
from physeme.model.spec import base_name

P = Phone

JAW_CHANNELS: Final = ("jaw_opening_deg", "jaw_slide_left_mm", "jaw_slide_right_mm")
"""Names of the three jaw parameters, in the order of every jaw array."""

SLIDE_MM_PER_DEG: Final = 0.08
"""Forward condyle slide per degree of opening, mm/deg."""

EXPONENT: Final = 1.0
"""Cohen–Massaro exponent c of every phone's dominance."""

GROUPS: Final[dict[str, tuple[str, ...]]] = {
    "closure": (
        "orbicularis_oris_marginal_upper",
        "orbicularis_oris_marginal_lower",
        "mentalis",
    ),
    "rounding": ("orbicularis_oris_peripheral_upper", "orbicularis_oris_peripheral_lower"),
    "spread": (
        "risorius",
        "zygomaticus_major",
        "zygomaticus_minor",
        "buccinator",
        "levator_anguli_oris",
    ),
    "lower_lip": ("depressor_labii_inferioris", "depressor_anguli_oris", "platysma"),
    "upper_lip": ("levator_labii_superioris", "levator_labii_superioris_alaeque_nasi"),
    "jaw": ("masseter",),
    "face": ("frontalis", "corrugator", "orbicularis_oculi", "procerus"),
}
"""Muscle groups (bilateral base names, without ``_l``/``_r``) that share a dominance α.
The jaw parameters belong to ``"jaw"``."""


@functools.cache
def muscle_names() -> tuple[str, ...]:
    """The generated face's 39 muscles, in the model's order (the activation columns)."""
    from physeme.model.generate import muscles  # the fibre geometry takes ~0.1 s

    return tuple(m.name for m in muscles())


def _group_of() -> dict[str, str]:
    return {base: group for group, bases in GROUPS.items() for base in bases}


@dataclasses.dataclass(frozen=True)
class JawPose:
    """The jaw's three kinematic parameters.

    Attributes:
        opening_deg: Rotation about the TMJ axis, degrees; positive opens.
        slide_left_mm: Left condyle slide, mm, along the model's slide direction.
        slide_right_mm: Right condyle slide, mm.
    """

    opening_deg: float
    slide_left_mm: float
    slide_right_mm: float

    @classmethod
    def opening(cls, degrees: float) -> JawPose:
        """A symmetric pose: ``degrees`` of opening, both condyles slid with it."""
        slide = SLIDE_MM_PER_DEG * max(degrees, 0.0)
        return cls(degrees, slide, slide)

    def as_array(self) -> npt.NDArray[np.float64]:
        """``[opening_deg, slide_left_mm, slide_right_mm]``."""
        return np.array([self.opening_deg, self.slide_left_mm, self.slide_right_mm])


@dataclasses.dataclass(frozen=True)
class Dominance:
    """A phone's Cohen–Massaro dominance ``D(τ) = α_k exp(−θ |τ|^c)`` (see the module docs).

    Attributes:
        magnitude: α per channel: every muscle name and every :data:`JAW_CHANNELS` name.
        theta_rise: θ before the centre (τ < 0), s^−c.
        theta_decay: θ after the centre (τ ≥ 0), s^−c.
        exponent: c.
    """

    magnitude: Mapping[str, float]
    theta_rise: float
    theta_decay: float
    exponent: float = EXPONENT


@dataclasses.dataclass(frozen=True)
class ArticulatoryTarget:
    """What the face does at the centre of one phone.

    Attributes:
        phone: The phone.
        activations: Activation in [0, 1] of every muscle of :func:`muscle_names`.
        jaw: The jaw pose.
        dominance: How strongly and how far the target pulls the signal.
    """

    phone: Phone
    activations: Mapping[str, float]
    jaw: JawPose
    dominance: Dominance


# Per phone: (activations by base name, jaw opening deg, α by group (default 1),
# rise and decay widths in ms).
_Spec = tuple[dict[str, float], float, dict[str, float], float, float]

_VOWEL_W: Final = (80.0, 70.0)
_VOWEL_OPENING: Final = 1.5  # α of a vowel's closure muscles: vowels open the lips
_PAUSE_HOLD: Final = 3.0  # α of a pause: the face settles at rest in silence
_CONS_W: Final = (50.0, 45.0)
_LABIAL_W: Final = (35.0, 30.0)
_ROUND_CONS_W: Final = (70.0, 50.0)
_TONGUE: Final = {
    "closure": 0.3,
    "rounding": 0.3,
    "spread": 0.3,
    "lower_lip": 0.3,
    "upper_lip": 0.3,
}
_BILABIAL_A: Final = {
    "closure": 10.0,
    "lower_lip": 4.0,
    "upper_lip": 2.0,
    "spread": 0.5,
    "jaw": 3.0,
}
_LABIODENTAL_A: Final = {
    "closure": 6.0,
    "lower_lip": 5.0,
    "upper_lip": 2.0,
    "rounding": 0.8,
    "spread": 0.5,
    "jaw": 2.0,
}
_SIBILANT_A: Final = {"closure": 0.5, "rounding": 0.5, "spread": 0.8, "lower_lip": 0.5, "jaw": 3.0}


def _bilabial(compression: float, jaw: float) -> _Spec:
    return (
        {
            "orbicularis_oris_marginal_upper": compression,
            "orbicularis_oris_marginal_lower": compression,
            "mentalis": 0.45 * compression,
            "orbicularis_oris_peripheral_upper": 0.15,
            "orbicularis_oris_peripheral_lower": 0.15,
            "buccinator": 0.1,
        },
        jaw,
        _BILABIAL_A,
        *_LABIAL_W,
    )


def _rounded(protrusion: float, jaw: float, alpha: float, extra: dict[str, float]) -> _Spec:
    acts = {
        "orbicularis_oris_peripheral_upper": protrusion,
        "orbicularis_oris_peripheral_lower": protrusion,
        "orbicularis_oris_marginal_upper": 0.35 * protrusion,
        "orbicularis_oris_marginal_lower": 0.35 * protrusion,
        "mentalis": 0.15 * protrusion,
        **extra,
    }
    return acts, jaw, {"rounding": alpha, "spread": alpha, "closure": _VOWEL_OPENING}, *_VOWEL_W


def _postalveolar(marginal: float, jaw: float) -> _Spec:
    return (
        {
            "orbicularis_oris_peripheral_upper": 0.5,
            "orbicularis_oris_peripheral_lower": 0.5,
            "orbicularis_oris_marginal_upper": marginal,
            "orbicularis_oris_marginal_lower": marginal,
            "levator_labii_superioris": 0.12,
            "depressor_labii_inferioris": 0.1,
        },
        jaw,
        {"rounding": 2.0, "spread": 1.5, "jaw": 2.0},
        *_ROUND_CONS_W,
    )


def _spread(risorius: float, zygomatic: float, jaw: float, alpha: dict[str, float]) -> _Spec:
    return (
        {
            "risorius": risorius,
            "zygomaticus_major": zygomatic,
            "zygomaticus_minor": 0.2 * zygomatic,
            "buccinator": 0.7 * risorius,
            "levator_anguli_oris": 0.3 * zygomatic,
        },
        jaw,
        alpha,
        *_VOWEL_W,
    )


def _open(jaw: float, depressor: float, extra: dict[str, float]) -> _Spec:
    acts = {
        "depressor_labii_inferioris": depressor,
        "depressor_anguli_oris": 0.3 * depressor,
        "platysma": 0.3 * depressor,
        **extra,
    }
    return acts, jaw, {"jaw": 2.0, "lower_lip": 1.5, "closure": _VOWEL_OPENING}, *_VOWEL_W


def _tongue(jaw: float, extra: dict[str, float] | None = None, lips: float = 0.3) -> _Spec:
    alpha = {group: lips for group in _TONGUE}
    return (extra or {}), jaw, {**alpha, "jaw": 1.5}, *_CONS_W


_SPECS: Final[dict[Phone, _Spec]] = {
    # bilabial
    P.P: _bilabial(0.75, 1.0),
    P.B: _bilabial(0.75, 1.0),
    P.M: _bilabial(0.6, 1.5),
    # labiodental
    **{
        phone: (
            {
                "orbicularis_oris_marginal_lower": 0.45,
                "orbicularis_oris_peripheral_lower": 0.15,
                "mentalis": 0.35,
                "levator_labii_superioris": 0.15,
            },
            3.0,
            _LABIODENTAL_A,
            *_CONS_W,
        )
        for phone in (P.F, P.V)
    },
    # rounded
    P.W: (*_rounded(0.75, 3.0, 3.0, {})[:3], *_ROUND_CONS_W),
    P.UW: _rounded(0.7, 4.0, 2.5, {}),
    P.UH: _rounded(0.45, 6.0, 1.5, {}),
    P.OW: _rounded(0.55, 9.0, 2.0, {"depressor_labii_inferioris": 0.1}),
    P.AO: _rounded(0.4, 12.0, 1.5, {"depressor_labii_inferioris": 0.2}),
    P.OY: _rounded(0.45, 9.0, 1.5, {"risorius": 0.1}),
    P.R: (*_rounded(0.4, 4.0, 1.5, {})[:3], *_ROUND_CONS_W),
    # post-alveolar
    P.SH: _postalveolar(0.1, 3.0),
    P.ZH: _postalveolar(0.1, 3.0),
    P.CH: _postalveolar(0.2, 2.5),
    P.JH: _postalveolar(0.2, 2.5),
    # spread
    P.IY: _spread(0.5, 0.3, 3.0, {"spread": 2.0, "rounding": 2.0, "closure": _VOWEL_OPENING}),
    P.IH: _spread(0.35, 0.2, 5.0, {"spread": 1.5, "rounding": 1.5, "closure": _VOWEL_OPENING}),
    P.EY: _spread(0.4, 0.25, 7.0, {"spread": 1.5, "rounding": 1.5, "closure": _VOWEL_OPENING}),
    P.S: (*_spread(0.3, 0.12, 2.0, _SIBILANT_A)[:3], *_CONS_W),
    P.Z: (*_spread(0.25, 0.1, 2.0, _SIBILANT_A)[:3], *_CONS_W),
    P.Y: (*_spread(0.3, 0.15, 3.0, {"spread": 1.5, "rounding": 1.0})[:3], *_CONS_W),
    # open
    P.AA: _open(15.0, 0.3, {}),
    P.AE: _open(13.0, 0.35, {"risorius": 0.25, "zygomaticus_major": 0.1}),
    P.AH: _open(10.0, 0.2, {}),
    P.AW: _open(
        12.0,
        0.25,
        {"orbicularis_oris_peripheral_upper": 0.25, "orbicularis_oris_peripheral_lower": 0.25},
    ),
    P.AY: _open(12.0, 0.25, {"risorius": 0.15}),
    # the rest
    P.EH: (
        {"depressor_labii_inferioris": 0.15, "risorius": 0.2, "buccinator": 0.1},
        9.0,
        {"jaw": 1.5, "closure": _VOWEL_OPENING},
        *_VOWEL_W,
    ),
    P.ER: (
        {
            "orbicularis_oris_peripheral_upper": 0.3,
            "orbicularis_oris_peripheral_lower": 0.3,
            "orbicularis_oris_marginal_upper": 0.1,
            "orbicularis_oris_marginal_lower": 0.1,
        },
        5.0,
        {"rounding": 1.2, "closure": _VOWEL_OPENING},
        *_VOWEL_W,
    ),
    P.T: _tongue(4.0),
    P.D: _tongue(4.0),
    P.N: _tongue(4.0),
    P.L: _tongue(5.0),
    P.K: _tongue(5.0),
    P.G: _tongue(5.0),
    P.NG: _tongue(4.0),
    P.HH: ({}, 6.0, {group: 0.2 for group in (*_TONGUE, "jaw")}, *_CONS_W),
    P.TH: _tongue(4.0, {"depressor_labii_inferioris": 0.1, "levator_labii_superioris": 0.05}, 0.6),
    P.DH: _tongue(4.0, {"depressor_labii_inferioris": 0.1, "levator_labii_superioris": 0.05}, 0.6),
    # the neutral face
    P.PAU: ({}, 0.0, {group: _PAUSE_HOLD for group in GROUPS}, 60.0, 60.0),
}


def _build(phone: Phone, spec: _Spec, names: tuple[str, ...]) -> ArticulatoryTarget:
    acts, jaw_deg, alpha, rise_ms, decay_ms = spec
    group_of = _group_of()
    bases = {base_name(name) for name in names}
    unknown = sorted(set(acts) - bases)
    if unknown:
        raise ValueError(f"{phone.value}: targets name muscles the face lacks: {unknown}")
    activations = {name: float(acts.get(base_name(name), 0.0)) for name in names}
    magnitude = {
        name: float(alpha.get(group_of.get(base_name(name), "face"), 1.0)) for name in names
    }
    magnitude.update({channel: float(alpha.get("jaw", 1.0)) for channel in JAW_CHANNELS})
    jaw = JawPose.opening(jaw_deg) if not phone.is_pause else JawPose(0.0, 0.0, 0.0)
    dominance = Dominance(
        magnitude=magnitude,
        theta_rise=(rise_ms / 1e3) ** -EXPONENT,
        theta_decay=(decay_ms / 1e3) ** -EXPONENT,
    )
    return ArticulatoryTarget(phone, activations, jaw, dominance)


@functools.cache
def speech_targets() -> Mapping[Phone, ArticulatoryTarget]:
    """The target of every phone of the set, ``pau`` included (see the module docs).

    Returns:
        Phone → target, over the muscles of :func:`muscle_names`.
    """
    names = muscle_names()
    return {phone: _build(phone, _SPECS[phone], names) for phone in Phone}


@dataclasses.dataclass(frozen=True, eq=False)
class TargetArrays:
    """The targets as arrays over channels: the muscles, then :data:`JAW_CHANNELS`.

    Attributes:
        phones: Row order.
        channels: Column order: #muscles muscle names, then the 3 jaw channels.
        values: #phones × #channels target values (activations, then degrees and mm).
        magnitude: #phones × #channels dominance α.
        theta_rise: #phones, s^−c.
        theta_decay: #phones, s^−c.
        exponent: #phones, c.
    """

    phones: tuple[Phone, ...]
    channels: tuple[str, ...]
    values: npt.NDArray[np.float64]
    magnitude: npt.NDArray[np.float64]
    theta_rise: npt.NDArray[np.float64]
    theta_decay: npt.NDArray[np.float64]
    exponent: npt.NDArray[np.float64]

    def row(self, phone: Phone) -> int:
        """The row of ``phone``."""
        return self.phones.index(phone)


def target_arrays(targets: Mapping[Phone, ArticulatoryTarget] | None = None) -> TargetArrays:
    """Packs targets into arrays (every phone of the set must have one).

    Args:
        targets: Phone → target; default :func:`speech_targets`.

    Returns:
        The arrays, rows in :class:`~physeme.align.phones.Phone` order.

    Raises:
        ValueError: A phone lacks a target, or targets disagree on the muscles.
    """
    targets = speech_targets() if targets is None else targets
    phones = tuple(Phone)
    missing = [p.value for p in phones if p not in targets]
    if missing:
        raise ValueError(f"no articulatory target for {missing}")
    muscles = tuple(targets[phones[0]].activations)
    channels = (*muscles, *JAW_CHANNELS)
    values = np.zeros((len(phones), len(channels)))
    magnitude = np.zeros_like(values)
    for row, phone in enumerate(phones):
        target = targets[phone]
        if tuple(target.activations) != muscles:
            raise ValueError(f"{phone.value}: target muscles differ from {phones[0].value}'s")
        values[row] = [*target.activations.values(), *target.jaw.as_array()]
        magnitude[row] = [target.dominance.magnitude[channel] for channel in channels]
    return TargetArrays(
        phones=phones,
        channels=channels,
        values=values,
        magnitude=magnitude,
        theta_rise=np.array([targets[p].dominance.theta_rise for p in phones]),
        theta_decay=np.array([targets[p].dominance.theta_decay for p in phones]),
        exponent=np.array([targets[p].dominance.exponent for p in phones]),
    )


def channel_groups(channels: tuple[str, ...]) -> npt.NDArray[np.int64]:
    """Index of each channel's group in :data:`GROUPS` (jaw channels in ``"jaw"``)."""
    group_of = _group_of()
    order = list(GROUPS)
    return np.array(
        [
            order.index("jaw")
            if c in JAW_CHANNELS
            else order.index(group_of.get(base_name(c), "face"))
            for c in channels
        ],
        dtype=np.int64,
    )
