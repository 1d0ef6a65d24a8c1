"""Selection: the pair-cost table is the overlap integral; annealing finds the optimum."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from physeme.synth import (
    AnnealOptions,
    anneal,
    arrange,
    build_problem,
    candidates_for,
    exhaustive,
    optimal,
    place,
    select_physemes,
)
from physeme.synth.arrange import SignalBank

if "synth_helpers" not in sys.modules:
    _spec = importlib.util.spec_from_file_location(
        "synth_helpers", Path(__file__).with_name("helpers.py")
    )
    assert _spec is not None and _spec.loader is not None
    sys.modules["synth_helpers"] = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(sys.modules["synth_helpers"])
helpers = sys.modules["synth_helpers"]

PHONES = ["p", "aa", "t", "s", "iy", "m", "ow", "k", "eh", "n", "l", "z"]


def _random_physeme(label: str, rng: np.random.Generator, muscles: int = 4) -> object:
    base = rng.uniform(0.1, 0.9, muscles)
    amp = rng.uniform(0.0, 0.3, muscles)
    freq = rng.uniform(2.0, 12.0, muscles)
    phase = rng.uniform(0, 2 * math.pi, muscles)
    return helpers.make_physeme(
        label,
        float(rng.uniform(0.05, 0.2)),
        lead_in_s=float(rng.uniform(0.02, 0.2)),
        lead_out_s=float(rng.uniform(0.02, 0.2)),
        value=lambda tau: base + amp * np.sin(freq * tau[:, None] + phase),
        muscles=muscles,
    )


def _problem(
    seed: int, slots: int, sizes: tuple[int, int], pause: bool = True
) -> object:
    rng = np.random.default_rng(seed)
    phones = [
        (PHONES[i % len(PHONES)], float(rng.uniform(0.05, 0.2))) for i in range(slots)
    ]
    if pause:
        phones = [("pau", 0.1), *phones, ("pau", 0.1)]
    target = helpers.timeline(*phones)
    candidates = [
        [None]
        if phone == "pau"
        else [_random_physeme(phone, rng) for _ in range(int(rng.integers(*sizes)))]
        for phone, _ in phones
    ]
    return build_problem(target, candidates, quadrature=8)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_annealing_finds_the_exhaustive_optimum(seed: int) -> None:
    problem = _problem(seed, slots=4, sizes=(3, 7))
    best = exhaustive(problem)
    found = anneal(problem, AnnealOptions(seed=seed))
    assert found.cost == pytest.approx(best.cost, rel=1e-12, abs=1e-15)
    assert found.choice == best.choice
    assert optimal(problem).cost == pytest.approx(best.cost, rel=1e-12)


@pytest.mark.parametrize("seed", [10, 11, 21, 35])
def test_annealing_matches_dynamic_programming_on_a_sentence(seed: int) -> None:
    # 14 slots, 5-15 unrelated candidates each (harder than real data, where a phone's
    # physemes resemble each other): about 10¹³ arrangements.
    problem = _problem(seed, slots=12, sizes=(5, 16))
    found = anneal(problem, AnnealOptions(seed=seed))
    assert found.cost == pytest.approx(optimal(problem).cost, rel=1e-9)


def test_the_same_seed_gives_the_same_arrangement() -> None:
    problem = _problem(5, slots=8, sizes=(5, 12))
    short = AnnealOptions(
        seed=42, sweeps=5, restarts=1
    )  # short: results depend on the seed
    first, again = anneal(problem, short), anneal(problem, short)
    assert first == again
    rebuilt = _problem(5, slots=8, sizes=(5, 12))
    assert anneal(rebuilt, short) == first  # same data, same seed, same answer


def test_pair_costs_are_the_overlap_integrals() -> None:
    problem = _problem(7, slots=2, sizes=(2, 4), pause=False)
    i, a, b = 0, 1, 0
    left = place(problem.timeline, [problem.candidates[0][a], problem.candidates[1][b]])
    bank = SignalBank(left, 4 + 9)
    boundary = left[0].end_s
    d = torch.zeros(13)
    d[:4] = 1.0

    def integral(lo: float, hi: float) -> float:
        t = torch.linspace(lo, hi, 20001, dtype=torch.float64)
        values = bank.at(torch.stack((t, t)))
        integrand = (((values[0] - values[1]) * d) ** 2).sum(-1).double()
        return float(torch.trapezoid(integrand, t))

    expected = integral(boundary, boundary + left[0].lead_out_s) + integral(
        boundary - left[1].lead_in_s, boundary
    )
    assert float(problem.pair_costs[i, a, b]) == pytest.approx(expected, rel=2e-3)


def test_muscle_weights_scale_the_cost() -> None:
    rng = np.random.default_rng(3)
    target = helpers.timeline(("p", 0.1), ("aa", 0.1))
    candidates = [[_random_physeme("p", rng)], [_random_physeme("aa", rng)]]
    plain = build_problem(target, candidates)
    doubled = build_problem(target, candidates, channel_weights=torch.full((4,), 2.0))
    only_first = build_problem(
        target, candidates, channel_weights=torch.tensor([1.0, 0, 0, 0])
    )
    assert float(doubled.pair_costs[0, 0, 0]) == pytest.approx(
        4 * float(plain.pair_costs[0, 0, 0])
    )
    assert float(only_first.pair_costs[0, 0, 0]) < float(plain.pair_costs[0, 0, 0])
    with pytest.raises(ValueError, match="channel_weights"):
        build_problem(target, candidates, channel_weights=torch.ones(5))


def test_selection_feeds_arrangement() -> None:
    rng = np.random.default_rng(9)
    library = {
        phone: [_random_physeme(phone.value, rng) for _ in range(6)]
        for phone in (helpers.timeline(("p", 0.1), ("aa", 0.1)).phones)
    }
    target = helpers.timeline(("pau", 0.1), ("p", 0.08), ("aa", 0.2), ("pau", 0.1))
    problem = build_problem(target, candidates_for(target, library, max_candidates=4))
    assert problem.sizes == (1, 4, 4, 1)
    choice = anneal(problem).choice
    blended = arrange(target, problem.physemes(choice))
    assert blended.activations.shape[1] == 4
    chosen, selection = select_physemes(target, library, max_candidates=4)
    assert selection.choice == choice and chosen == problem.physemes(choice)
    with pytest.raises(ValueError, match="no physemes for phone"):
        candidates_for(helpers.timeline(("s", 0.1)), library)


def test_exhaustive_refuses_huge_problems() -> None:
    problem = _problem(1, slots=9, sizes=(12, 13), pause=False)
    with pytest.raises(ValueError, match="too many"):
        exhaustive(problem)
