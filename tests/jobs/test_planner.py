"""Shard planner: properties checked over many random inputs, plus worked examples."""

from __future__ import annotations

import itertools
import math
import random
from collections import defaultdict
from dataclasses import dataclass

import pytest
from physeme.jobs import CostModel, PlannedShard, ShardPlanError, plan_shards

CASES = 600


@dataclass(frozen=True)
class Case:
    """Arguments of one random call of plan_shards."""

    takes: dict[str, int]
    cost: CostModel[str]
    shard_count: int | None
    target_cost: float | None
    burn_in_frames: int
    min_shard_frames: int | None

    def plan(self) -> list[PlannedShard[str]]:
        return plan_shards(
            self.takes,
            cost=self.cost,
            shard_count=self.shard_count,
            target_cost=self.target_cost,
            burn_in_frames=self.burn_in_frames,
            min_shard_frames=self.min_shard_frames,
        )


def _random_case(rng: random.Random) -> Case:
    takes = {
        f"take-{i}": rng.choice([0, 1, 2, 3, rng.randint(1, 50), rng.randint(50, 3000)])
        for i in range(rng.randint(1, 12))
    }
    cost: CostModel[str] = CostModel(
        seconds_per_frame=rng.uniform(0.05, 5.0),
        seconds_per_shard=rng.choice([0.0, rng.uniform(0.0, 30.0)]),
        take_factor={t: rng.uniform(0.2, 5.0) for t in takes if rng.random() < 0.5},
    )
    mode = rng.choice(["count", "cost", "both"])
    total = sum(cost.frame_cost(t) * n for t, n in takes.items()) or 1.0
    return Case(
        takes=takes,
        cost=cost,
        shard_count=rng.randint(1, 80) if mode != "cost" else None,
        target_cost=(
            total / rng.uniform(1, 60) + cost.seconds_per_shard
            if mode != "count"
            else None
        ),
        burn_in_frames=rng.choice([0, 1, 3, rng.randint(0, 40)]),
        min_shard_frames=rng.choice([None, None, 1, rng.randint(1, 60)]),
    )


def _by_take(plan: list[PlannedShard[str]]) -> dict[str, list[PlannedShard[str]]]:
    grouped: dict[str, list[PlannedShard[str]]] = defaultdict(list)
    for shard in plan:
        grouped[shard.take].append(shard)
    return grouped


@pytest.mark.parametrize("seed", range(CASES))
def test_plan_properties(seed: int) -> None:
    rng = random.Random(seed)
    case = _random_case(rng)
    takes, cost, burn_in = case.takes, case.cost, case.burn_in_frames
    min_frames = (
        max(1, burn_in) if case.min_shard_frames is None else case.min_shard_frames
    )
    plan = case.plan()

    # Ordered, indexed, in take order.
    assert [s.index for s in plan] == list(range(len(plan)))
    order = list(takes)
    assert [order.index(s.take) for s in plan] == sorted(
        order.index(s.take) for s in plan
    )

    # Every frame of every take is committed by exactly one shard.
    committed: dict[str, list[int]] = defaultdict(list)
    for shard in plan:
        committed[shard.take].extend(range(shard.commit_start, shard.end))
    for take, frames in takes.items():
        assert sorted(committed.get(take, [])) == list(range(frames)), take
        assert len(committed.get(take, [])) == frames

    grouped = _by_take(plan)
    assert set(grouped) == {t for t, n in takes.items() if n > 0}
    for take, shards in grouped.items():
        # Contiguous: each commit range starts where the previous one ended.
        assert shards[0].commit_start == 0 and shards[-1].end == takes[take]
        for before, after in itertools.pairwise(shards):
            assert after.commit_start == before.end
        sizes = [s.commit_frames for s in shards]
        assert max(sizes) - min(sizes) <= 1, (
            "pieces of a take differ by at most a frame"
        )
        if len(shards) > 1:
            assert min(sizes) >= min_frames
        for shard in shards:
            # Burn-in: at most what was asked, never before the take's first frame.
            assert 0 <= shard.solve_start <= shard.commit_start < shard.end
            assert shard.burn_in_frames == min(burn_in, shard.commit_start)
            assert shard.estimated_cost == pytest.approx(
                cost.shard_cost(take, shard.solve_frames)
            )
        assert shards[0].burn_in_frames == 0

    # Counts: at least one per non-empty take; exactly the count asked for when possible.
    shard_count = case.shard_count
    most = sum(max(1, n // min_frames) for n in takes.values() if n > 0)
    if shard_count is not None and case.target_cost is None:
        assert len(plan) == min(most, max(len(grouped), shard_count))

    # Cost cap: no shard above the target unless its take could not be split further.
    target = case.target_cost
    if target is not None:
        for take, shards in grouped.items():
            if len(shards) < max(1, takes[take] // min_frames):
                assert max(s.estimated_cost for s in shards) <= target + 1e-9


@pytest.mark.parametrize("seed", range(200))
def test_count_plans_are_balanced(seed: int) -> None:
    # With k takes and n shards, the greedy split keeps the largest shard within
    # total / (n - k + 1) plus one frame's rounding, burn-in and a shard's overhead.
    rng = random.Random(10_000 + seed)
    takes = {f"t{i}": rng.randint(200, 5000) for i in range(rng.randint(1, 6))}
    cost: CostModel[str] = CostModel(
        seconds_per_frame=rng.uniform(0.1, 2.0),
        seconds_per_shard=rng.uniform(0, 5),
        take_factor={t: rng.uniform(0.5, 2.0) for t in takes},
    )
    burn_in = rng.randint(0, 10)
    shard_count = rng.randint(len(takes), 8 * len(takes))
    plan = plan_shards(
        takes, cost=cost, shard_count=shard_count, burn_in_frames=burn_in
    )
    assert len(plan) == shard_count
    total = sum(cost.frame_cost(t) * n for t, n in takes.items())
    worst_frame = max(cost.frame_cost(t) for t in takes)
    slack = worst_frame * (1 + burn_in) + cost.seconds_per_shard
    largest = max(s.estimated_cost for s in plan)
    assert largest <= total / (shard_count - len(takes) + 1) + slack
    if shard_count >= 2 * len(takes):
        mean = sum(s.estimated_cost for s in plan) / len(plan)
        assert largest <= 2 * mean + slack


def test_one_take_splits_into_equal_pieces_with_burn_in() -> None:
    plan = plan_shards({"a": 10}, shard_count=3, burn_in_frames=2)
    assert [(s.solve_start, s.commit_start, s.end) for s in plan] == [
        (0, 0, 4),
        (2, 4, 7),
        (5, 7, 10),
    ]
    assert [s.burn_in_frames for s in plan] == [0, 2, 2]


def test_shards_never_span_takes_and_favour_the_expensive_take() -> None:
    cost: CostModel[int] = CostModel(seconds_per_frame=1.0, take_factor={2: 4.0})
    plan = plan_shards({1: 100, 2: 100}, cost=cost, shard_count=5)
    per_take = {t: sum(1 for s in plan if s.take == t) for t in (1, 2)}
    assert per_take == {1: 1, 2: 4}
    assert max(s.estimated_cost for s in plan) == 100.0


def test_target_cost_caps_every_shard() -> None:
    cost: CostModel[str] = CostModel(seconds_per_frame=0.5, seconds_per_shard=10.0)
    plan = plan_shards(
        {"a": 1000, "b": 30}, cost=cost, target_cost=100.0, burn_in_frames=5
    )
    assert all(s.estimated_cost <= 100.0 for s in plan)
    assert sum(1 for s in plan if s.take == "b") == 1
    assert math.isclose(plan[0].estimated_cost, 10.0 + 0.5 * plan[0].solve_frames)


def test_count_and_cost_together_give_at_least_the_count() -> None:
    plan = plan_shards({"a": 100}, target_cost=60.0, shard_count=4)
    assert len(plan) == 4
    plan = plan_shards({"a": 100}, target_cost=10.0, shard_count=4)
    assert len(plan) == 10


def test_short_takes_are_not_cut_below_the_minimum() -> None:
    plan = plan_shards({"a": 10}, shard_count=8, burn_in_frames=4)
    assert [s.commit_frames for s in plan] == [5, 5]
    plan = plan_shards({"a": 10}, shard_count=8, burn_in_frames=4, min_shard_frames=1)
    assert len(plan) == 8
    assert plan_shards({"a": 0, "b": 0}, shard_count=3) == []


@pytest.mark.parametrize(
    "arguments",
    [
        {},
        {"shard_count": 0},
        {"target_cost": 0.0},
        {"target_cost": float("inf")},
        {"shard_count": 2, "burn_in_frames": -1},
        {"shard_count": 2, "min_shard_frames": 0},
        {"shard_count": 2, "cost": CostModel(seconds_per_frame=0.0)},
        {"shard_count": 2, "cost": CostModel(seconds_per_shard=float("nan"))},
        {"shard_count": 2, "cost": CostModel(take_factor={"a": -1.0})},
    ],
)
def test_bad_inputs_are_refused(arguments: dict[str, object]) -> None:
    with pytest.raises(ShardPlanError):
        plan_shards({"a": 10}, **arguments)  # type: ignore[arg-type]


def test_negative_frame_counts_are_refused() -> None:
    with pytest.raises(ShardPlanError, match="negative"):
        plan_shards({"a": -1}, shard_count=1)
