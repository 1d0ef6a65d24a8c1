"""Articulatory targets: one per phone, bounded, symmetric, true to the phone classes."""

from __future__ import annotations

import numpy as np
import pytest
from physeme.align.phones import Phone
from physeme.capture.speech.targets import (
    GROUPS,
    JAW_CHANNELS,
    JawPose,
    base_name,
    muscle_names,
    speech_targets,
    target_arrays,
)
from physeme.model.generate import muscles
from physeme.model.spec import Jaw

P = Phone


def _act(phone: Phone, base: str) -> float:
    return speech_targets()[phone].activations[f"{base}_l"]


def test_targets_cover_every_phone_over_the_generated_faces_muscles() -> None:
    names = muscle_names()
    assert names == tuple(m.name for m in muscles())
    assert len(names) == 39
    targets = speech_targets()
    assert set(targets) == set(Phone)
    for target in targets.values():
        assert tuple(target.activations) == names
        assert set(target.dominance.magnitude) == {*names, *JAW_CHANNELS}
    grouped = {base for bases in GROUPS.values() for base in bases}
    assert {base_name(n) for n in names} == grouped  # every muscle is in one group


def test_targets_are_bounded_and_within_the_jaws_range() -> None:
    jaw = Jaw(
        tmj_axis_point=(0, 0, 0),
        tmj_axis_direction=(1, 0, 0),
        slide_direction=(0, 0, 1),
        condyle_left=(1, 0, 0),
        condyle_right=(-1, 0, 0),
    )
    for target in speech_targets().values():
        assert all(0.0 <= a <= 1.0 for a in target.activations.values())
        assert (
            jaw.opening_range_deg[0]
            <= target.jaw.opening_deg
            <= jaw.opening_range_deg[1]
        )
        for slide in (target.jaw.slide_left_mm, target.jaw.slide_right_mm):
            assert jaw.slide_range_mm[0] <= slide <= jaw.slide_range_mm[1]
        d = target.dominance
        assert min(d.magnitude.values()) > 0 and d.theta_rise > 0 and d.theta_decay > 0


def test_targets_are_bilaterally_symmetric() -> None:
    for target in speech_targets().values():
        for name, value in target.activations.items():
            if name.endswith("_l"):
                assert target.activations[name[:-2] + "_r"] == value, name
                assert (
                    target.dominance.magnitude[name[:-2] + "_r"]
                    == (target.dominance.magnitude[name])
                )
        assert target.jaw.slide_left_mm == target.jaw.slide_right_mm


def test_pause_is_the_neutral_face() -> None:
    pause = speech_targets()[P.PAU]
    assert all(a == 0.0 for a in pause.activations.values())
    assert pause.jaw == JawPose(0.0, 0.0, 0.0)


@pytest.mark.parametrize("phone", [P.P, P.B, P.M])
def test_bilabials_close_and_compress_the_lips_with_the_jaw_nearly_closed(
    phone: Phone,
) -> None:
    target = speech_targets()[phone]
    assert _act(phone, "orbicularis_oris_marginal_upper") >= 0.5
    assert _act(phone, "orbicularis_oris_marginal_lower") >= 0.5
    assert _act(phone, "mentalis") > 0.2
    assert target.jaw.opening_deg <= 1.5
    others = [p for p in Phone if p not in (P.P, P.B, P.M, P.F, P.V)]  # f v: lower lip
    closure = target.dominance.magnitude["orbicularis_oris_marginal_upper_l"]
    assert closure > 3 * max(
        speech_targets()[p].dominance.magnitude["orbicularis_oris_marginal_upper_l"]
        for p in others
    )


@pytest.mark.parametrize("phone", [P.F, P.V])
def test_labiodentals_raise_the_lower_lip(phone: Phone) -> None:
    target = speech_targets()[phone]
    assert _act(phone, "orbicularis_oris_marginal_lower") > 0.3
    assert _act(phone, "orbicularis_oris_marginal_upper") == 0.0
    assert _act(phone, "mentalis") > 0.2
    assert _act(phone, "depressor_labii_inferioris") == 0.0
    assert (
        target.dominance.magnitude["depressor_labii_inferioris_l"] > 2.0
    )  # held relaxed
    assert 2.0 <= target.jaw.opening_deg <= 5.0


def test_rounded_and_spread_phones() -> None:
    rounded = [P.W, P.UW, P.UH, P.OW, P.AO, P.OY, P.R, P.SH, P.ZH, P.CH, P.JH]
    spread = [P.IY, P.IH, P.EY, P.S, P.Z]
    for phone in rounded:
        assert _act(phone, "orbicularis_oris_peripheral_upper") >= 0.3, phone
        assert _act(phone, "risorius") <= 0.1, phone
    for phone in spread:
        assert _act(phone, "risorius") >= 0.25, phone
        assert _act(phone, "zygomaticus_major") > 0.0, phone
        assert _act(phone, "buccinator") > 0.0, phone
        assert _act(phone, "orbicularis_oris_peripheral_upper") == 0.0, phone
    for phone in (P.SH, P.ZH, P.CH, P.JH):
        assert 2.0 <= speech_targets()[phone].jaw.opening_deg <= 4.0


def test_open_vowels_open_the_jaw_by_height() -> None:
    opening = {p: t.jaw.opening_deg for p, t in speech_targets().items()}
    for phone in (P.AA, P.AE, P.AH, P.AW, P.AY):
        assert opening[phone] >= 10.0
        assert _act(phone, "depressor_labii_inferioris") > 0.1
    assert opening[P.AA] > opening[P.AE] > opening[P.EH] > opening[P.IH] > opening[P.IY]
    assert opening[P.AO] > opening[P.OW] > opening[P.UH] > opening[P.UW]


def test_target_arrays() -> None:
    arrays = target_arrays()
    assert arrays.values.shape == arrays.magnitude.shape == (40, 39 + 3)
    assert arrays.channels[-3:] == JAW_CHANNELS
    row = arrays.row(P.AA)
    assert arrays.values[row, -3] == speech_targets()[P.AA].jaw.opening_deg
    assert np.all(arrays.exponent > 0)
    with pytest.raises(ValueError, match="no articulatory target"):
        target_arrays({P.AA: speech_targets()[P.AA]})
