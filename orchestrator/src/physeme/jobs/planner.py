"""Cutting a job's takes into shards: contiguous frame ranges sized by estimated cost.

A shard solves the frames of one take in order, each warm-started from the previous one,
so a shard never spans two takes. A take that is cut at frame ``s`` makes the shard that
starts there solve ``burn_in_frames`` frames before ``s`` first (they converge the warm
start) without committing them: the previous shard commits those. Hence two ranges per
shard, both half-open and in frames of its take::

    solve  [solve_start, end)     what the worker solves, in order
    commit [commit_start, end)    what this shard writes to the store

with ``solve_start = max(0, commit_start - burn_in_frames)``; the first shard of a take has
no burn-in (``solve_start == commit_start == 0``). The commit ranges of a take's shards
tile ``[0, frames)``: every frame is committed by exactly one shard.

Sizing: the cost of a shard is estimated by a :class:`CostModel` (per-shard start-up plus
per-frame cost over the *solve* range, burn-in included). The planner either splits every
take until no shard costs more than ``target_cost``, or hands out ``shard_count`` shards
across the takes, each time splitting the take whose shards are currently the most
expensive (this minimises the largest shard's estimated cost; with ``k`` takes and ``n``
shards the largest is at most ``total / (n - k + 1)`` up to one frame's rounding). Both
may be given: first the cost cap, then more splits until there are ``shard_count``.
Within a take the pieces differ by at most one frame.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from physeme.jobs.errors import ShardPlanError

TakeKey = TypeVar("TakeKey", bound=Hashable)


@dataclass(frozen=True)
class CostModel(Generic[TakeKey]):
    """Estimated cost of solving frames, in seconds (or any consistent unit).

    Attributes:
        seconds_per_frame: Cost of one warm-started frame.
        seconds_per_shard: Fixed cost of a shard: loading the take, the cold first frame.
        take_factor: Per-take multiplier of ``seconds_per_frame`` (e.g. from marker count
            or a take's measured speed); takes not listed use 1.
    """

    seconds_per_frame: float = 1.0
    seconds_per_shard: float = 0.0
    take_factor: Mapping[TakeKey, float] = field(default_factory=dict)

    def frame_cost(self, take: TakeKey) -> float:
        """Cost of one frame of ``take``."""
        return self.seconds_per_frame * self.take_factor.get(take, 1.0)

    def shard_cost(self, take: TakeKey, solve_frames: int) -> float:
        """Cost of one shard of ``take`` that solves ``solve_frames`` frames (burn-in included)."""
        return self.seconds_per_shard + self.frame_cost(take) * solve_frames

    def validate(self) -> None:
        """Raises ShardPlanError if a cost is negative, not finite, or every cost is zero."""
        values = [self.seconds_per_frame, self.seconds_per_shard, *self.take_factor.values()]
        if any(not math.isfinite(v) or v < 0 for v in values):
            raise ShardPlanError(f"costs must be finite and non-negative, got {self}")
        if self.seconds_per_frame <= 0 or any(f <= 0 for f in self.take_factor.values()):
            raise ShardPlanError("seconds_per_frame and every take factor must be positive")


@dataclass(frozen=True)
class PlannedShard(Generic[TakeKey]):
    """One shard of a plan: a take and two half-open frame ranges of it.

    Attributes:
        index: Position in the plan, 0-based, in take order then frame order.
        take: The take's key, as given to :func:`plan_shards`.
        solve_start: First frame the worker solves (burn-in included).
        commit_start: First frame this shard commits.
        end: One past the last frame, solved and committed.
        estimated_cost: ``CostModel.shard_cost`` of the solve range.
    """

    index: int
    take: TakeKey
    solve_start: int
    commit_start: int
    end: int
    estimated_cost: float

    @property
    def burn_in_frames(self) -> int:
        """Frames solved only to warm-start, not committed: ``commit_start - solve_start``."""
        return self.commit_start - self.solve_start

    @property
    def commit_frames(self) -> int:
        """Frames this shard commits: ``end - commit_start``."""
        return self.end - self.commit_start

    @property
    def solve_frames(self) -> int:
        """Frames this shard solves: ``end - solve_start``."""
        return self.end - self.solve_start


def _piece_bound(
    cost: CostModel[TakeKey], take: TakeKey, frames: int, pieces: int, burn_in: int
) -> float:
    """An upper bound of the cost of each of ``pieces`` near-equal shards of a take."""
    largest = -(-frames // pieces)
    return cost.shard_cost(take, largest + (min(burn_in, frames - largest) if pieces > 1 else 0))


def plan_shards(
    takes: Mapping[TakeKey, int],
    *,
    cost: CostModel[TakeKey] | None = None,
    shard_count: int | None = None,
    target_cost: float | None = None,
    burn_in_frames: int = 0,
    min_shard_frames: int | None = None,
) -> list[PlannedShard[TakeKey]]:
    """Cuts takes into shards; see the module docstring for the ranges and the sizing.

    Args:
        takes: Frames per take, in the order the plan should follow; a take with no
            frames gets no shard.
        cost: How to estimate a shard's cost. Default: one unit per frame.
        shard_count: How many shards to make (e.g. at least the number of workers).
            Every non-empty take gets at least one, so a plan may have more; and no
            shard commits fewer than ``min_shard_frames``, so it may have fewer.
        target_cost: Largest estimated cost of a shard; takes are split until no shard
            is estimated above it (or its pieces reach ``min_shard_frames``).
        burn_in_frames: Frames solved before a split point to warm-start the shard that
            starts there, never reaching before the take's first frame.
        min_shard_frames: Fewest frames a shard commits. Default: ``burn_in_frames``
            (at least 1), so a shard never spends more on burn-in than it commits.

    Returns:
        The shards, ordered by take (as given) then frame.

    Raises:
        ShardPlanError: Neither ``shard_count`` nor ``target_cost`` given, or a count,
            cost or size out of range.
    """
    cost = cost if cost is not None else CostModel()
    cost.validate()
    if shard_count is None and target_cost is None:
        raise ShardPlanError("give shard_count, target_cost or both")
    if shard_count is not None and shard_count < 1:
        raise ShardPlanError(f"shard_count must be at least 1, got {shard_count}")
    if target_cost is not None and not (math.isfinite(target_cost) and target_cost > 0):
        raise ShardPlanError(f"target_cost must be positive and finite, got {target_cost}")
    if burn_in_frames < 0:
        raise ShardPlanError(f"burn_in_frames must be non-negative, got {burn_in_frames}")
    min_frames = max(1, burn_in_frames) if min_shard_frames is None else min_shard_frames
    if min_frames < 1:
        raise ShardPlanError(f"min_shard_frames must be at least 1, got {min_shard_frames}")
    for take, frames in takes.items():
        if frames < 0:
            raise ShardPlanError(f"take {take!r} has a negative frame count ({frames})")

    nonempty = [(take, frames) for take, frames in takes.items() if frames > 0]
    pieces = {take: 1 for take, _ in nonempty}
    most = {take: max(1, frames // min_frames) for take, frames in nonempty}

    if target_cost is not None:
        for take, frames in nonempty:
            while pieces[take] < most[take] and (
                _piece_bound(cost, take, frames, pieces[take], burn_in_frames) > target_cost
            ):
                pieces[take] += 1

    if shard_count is not None:
        # Max-heap of (bound of the take's current pieces, order) over takes that can split.
        heap = [
            (-_piece_bound(cost, take, frames, pieces[take], burn_in_frames), order, take, frames)
            for order, (take, frames) in enumerate(nonempty)
            if pieces[take] < most[take]
        ]
        heapq.heapify(heap)
        total = sum(pieces.values())
        while total < shard_count and heap:
            _, order, take, frames = heapq.heappop(heap)
            pieces[take] += 1
            total += 1
            if pieces[take] < most[take]:
                bound = _piece_bound(cost, take, frames, pieces[take], burn_in_frames)
                heapq.heappush(heap, (-bound, order, take, frames))

    plan: list[PlannedShard[TakeKey]] = []
    for take, frames in nonempty:
        count = pieces[take]
        small, extra = divmod(frames, count)
        start = 0
        for piece in range(count):
            end = start + small + (1 if piece < extra else 0)
            solve_start = max(0, start - burn_in_frames)
            plan.append(
                PlannedShard(
                    index=len(plan),
                    take=take,
                    solve_start=solve_start,
                    commit_start=start,
                    end=end,
                    estimated_cost=cost.shard_cost(take, end - solve_start),
                )
            )
            start = end
    return plan
