"""Arrangement: C¹ weights, normalized blend, lead clamp, time scaling, pauses."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from physeme.align import Phone
from physeme.synth import ArrangeOptions, arrange, place, placement_weights, smoothstep

_spec = importlib.util.spec_from_file_location(
    "synth_helpers", Path(__file__).with_name("helpers.py")
)
assert _spec is not None and _spec.loader is not None
helpers = importlib.util.module_from_spec(_spec)
sys.modules["synth_helpers"] = helpers
_spec.loader.exec_module(helpers)
make_physeme, timeline = helpers.make_physeme, helpers.timeline


def test_smoothstep_is_c1_with_flat_ends() -> None:
    s = torch.tensor([0.0, 1.0], dtype=torch.float64, requires_grad=True)
    value = smoothstep(s)
    (slope,) = torch.autograd.grad(value.sum(), s)
    assert value.tolist() == [0.0, 1.0]
    assert slope.tolist() == [0.0, 0.0]  # d/ds (3s² − 2s³) = 6s(1 − s)


def test_blend_weights_are_c1_across_every_knot() -> None:
    start, end = (
        torch.tensor([0.3], dtype=torch.float64),
        torch.tensor([0.5], dtype=torch.float64),
    )
    lead_in = torch.tensor([0.04], dtype=torch.float64)
    lead_out = torch.tensor([0.06], dtype=torch.float64)
    knots = [0.26, 0.3, 0.5, 0.56]
    h = 1e-9
    for knot in knots:
        for side in (-h, h):
            t = torch.tensor([[knot + side]], dtype=torch.float64, requires_grad=True)
            w = placement_weights(start, end, lead_in, lead_out, t)
            (slope,) = torch.autograd.grad(w.sum(), t)
            # One-sided slopes vanish at every knot: the weight is C¹ there.
            assert abs(float(slope)) < 1e-4, (knot, side, float(slope))
        left = placement_weights(
            start, end, lead_in, lead_out, torch.tensor([[knot - h]]).double()
        )
        right = placement_weights(
            start, end, lead_in, lead_out, torch.tensor([[knot + h]]).double()
        )
        assert abs(float(left - right)) < 1e-9  # and continuous
    inside = torch.linspace(0.2, 0.7, 5001, dtype=torch.float64)
    w = placement_weights(start, end, lead_in, lead_out, inside)[0]
    assert float(w.min()) == 0.0 and float(w.max()) == 1.0
    # The derivative is continuous everywhere: its largest jump between neighbours is tiny.
    slope = torch.diff(w) / torch.diff(inside)
    assert float(torch.diff(slope).abs().max()) < 0.5


def _word() -> tuple[object, list[object]]:
    target = timeline(
        ("pau", 0.1), ("p", 0.08), ("aa", 0.2), ("t", 0.06), ("pau", 0.15)
    )
    choices = [
        None,
        make_physeme("p", 0.1, lead_in_s=0.2, lead_out_s=0.2, value=0.2),
        make_physeme("aa", 0.25, lead_in_s=0.2, lead_out_s=0.2, value=0.8),
        make_physeme("t", 0.05, lead_in_s=0.2, lead_out_s=0.2, value=0.4),
        None,
    ]
    return target, choices


def test_the_blend_is_the_weight_normalized_average() -> None:
    target, choices = _word()
    blended = arrange(target, choices, ArrangeOptions(rate_hz=240.0))  # type: ignore[arg-type]
    weights = blended.weights()
    assert float(weights.sum(0).min()) >= 1.0 - 1e-12  # one body covers every instant
    values = torch.tensor([0.0, 0.2, 0.8, 0.4, 0.0], dtype=torch.float64)
    expected = (weights * values[:, None]).sum(0) / weights.sum(0)
    torch.testing.assert_close(
        blended.activations[:, 0].double(), expected, atol=1e-6, rtol=0
    )
    # Constant-one physemes everywhere blend to exactly one.
    ones = [
        None if c is None else make_physeme(c.label, 0.1, value=1.0)  # type: ignore[attr-defined]
        for c in choices
    ]
    target_speech = timeline(("p", 0.08), ("aa", 0.2), ("t", 0.06))
    only = arrange(target_speech, [o for o in ones if o is not None])
    torch.testing.assert_close(only.activations, torch.ones_like(only.activations))


def test_leads_are_clamped_to_a_fifth_of_the_neighbouring_body() -> None:
    target, choices = _word()
    placements = place(target, choices)  # type: ignore[arg-type]
    durations = [i.duration_s for i in target.intervals]  # type: ignore[attr-defined]
    for i, p in enumerate(placements):
        before = durations[i - 1] if i > 0 else 0.0
        after = durations[i + 1] if i + 1 < len(durations) else 0.0
        assert p.lead_in_s <= 0.2 * before + 1e-12
        assert p.lead_out_s <= 0.2 * after + 1e-12
    # The physemes' leads (scaled) are longer than the clamp, so the clamp is what holds.
    assert placements[2].lead_in_s == pytest.approx(0.2 * 0.08)
    assert placements[2].lead_out_s == pytest.approx(0.2 * 0.06)
    assert placements[0].lead_in_s == 0.0 and placements[-1].lead_out_s == 0.0
    blended = arrange(target, choices, ArrangeOptions(rate_hz=1000.0))  # type: ignore[arg-type]
    weights, times = blended.weights(), blended.times_s
    for i, p in enumerate(placements):
        outside = (times < p.support_start_s - 1e-9) | (times > p.support_end_s + 1e-9)
        assert not weights[i][outside].any()


def test_time_scaling_is_uniform_and_keeps_the_body_in_order() -> None:
    ramp = lambda tau: np.repeat(tau[:, None], 4, axis=1)
    # Body of 0.2 s into a slot of 0.1 s: factor 0.5 for body and leads alike.
    physeme = make_physeme("aa", 0.2, lead_in_s=0.1, lead_out_s=0.1, value=ramp)
    target = timeline(("m", 0.1), ("aa", 0.1), ("m", 0.1))
    m = make_physeme("m", 0.1, value=0.0)
    placements = place(target, [m, physeme, m], ArrangeOptions(lead_clamp_fraction=0.5))
    assert placements[1].scale == pytest.approx(0.5)
    assert placements[1].lead_in_s == pytest.approx(
        0.05
    )  # 0.1 s · 0.5, under the clamp
    blended = arrange(
        target, [None if False else m, physeme, m], ArrangeOptions(rate_hz=1000.0)
    )
    times = blended.times_s
    body = (times >= 0.1 + 0.02 + 1e-9) & (times < 0.2 - 0.02)  # away from the m leads
    got = blended.activations[body, 0].double()
    want = (times[body] - 0.1) / 0.5  # physeme time = (t − slot start) / factor
    torch.testing.assert_close(got, want, atol=2e-6, rtol=0)
    assert bool((torch.diff(got) > 0).all())  # the body plays forwards


def test_pauses_are_neutral_at_any_length() -> None:
    for length in (0.01, 0.5, 3.0):
        silent = arrange(timeline(("pau", length)), [None], muscle_count=5)
        # Samples at n / 120 s for every n with n / 120 < length.
        assert silent.activations.shape == (int(np.ceil(length * 120 - 1e-9)), 5)
        assert not silent.activations.any() and not silent.head_angular_velocity.any()
    target, choices = _word()
    blended = arrange(target, choices, ArrangeOptions(rate_hz=1000.0))  # type: ignore[arg-type]
    times = blended.times_s
    pause_middle = (times > 0.47 + 0.02) & (times < 0.59)
    assert not blended.activations[pause_middle].any()


def test_the_blended_signal_is_continuous() -> None:
    target, choices = _word()
    blended = arrange(target, choices, ArrangeOptions(rate_hz=4000.0))  # type: ignore[arg-type]
    steps = torch.diff(blended.activations[:, 0])
    # 0.8 over the shortest lead (0.2 · 0.06 s = 48 samples) is far below a jump.
    assert float(steps.abs().max()) < 0.05


def test_wrong_choices_are_refused() -> None:
    target = timeline(("p", 0.1), ("pau", 0.1))
    p = make_physeme("p", 0.1)
    with pytest.raises(ValueError, match="slot 0 is p"):
        arrange(target, [make_physeme("b", 0.1), None])
    with pytest.raises(ValueError, match="pause"):
        arrange(target, [p, p])
    with pytest.raises(ValueError, match="2 slots"):
        arrange(target, [p])
    with pytest.raises(ValueError, match="muscle"):
        arrange(timeline(("pau", 0.2)), [None])
    assert arrange(target, [p, None]).activations.shape[1] == 4
    assert Phone.PAU.is_pause
