"""Selection: which physeme fills each slot, by simulated annealing over a chain cost.

The cost of an arrangement (the reference's §5.2) is the discrepancy of overlapping
physemes, integrated over time:

    C = Σ over neighbouring slots (i, i+1) of ∫_overlap ‖D (x_i(t) − x_{i+1}(t))‖² dt

with ``D = diag(d)``, ``d_k`` = mean ``|∂X/∂a_k|`` of muscle k (from the inverse runs;
default 1), so weak muscles do not dominate. Leads are clamped to 20 % of the
neighbouring slot, so only neighbours overlap and the overlap of slot i's candidate a
with slot i+1's candidate b depends on (a, b) alone: the overlap is slot i's lead-out
``[e_i, e_i + lo_a]`` plus slot i+1's lead-in ``[e_i − li_b, e_i]``. Each integral is
a midpoint rule over ``quadrature`` points. All pair costs of all neighbouring slots are
computed up front as one padded (slots − 1, K, K) torch batch; an annealing move (one
slot's choice changes) then costs two table lookups per side, O(1).

Three solvers over the same table: :func:`anneal` (the reference's method,
deterministic for a seed), :func:`exhaustive` (every combination; small problems) and
:func:`optimal` (dynamic programming, exact for this chain cost at any size; a
cross-check). Pause slots have one candidate, the neutral pause.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch

from physeme.align.phones import Phone, PhoneTimeline
from physeme.physemes.physeme import Physeme
from physeme.synth.arrange import (
    EXTRA_CHANNELS,
    ArrangeOptions,
    Placement,
    SignalBank,
    place_one,
)

#: Combinations :func:`exhaustive` is willing to try.
EXHAUSTIVE_LIMIT = 2_000_000


@dataclasses.dataclass(frozen=True, eq=False)
class SelectionProblem:
    """Candidates per slot and the precomputed pair costs.

    Attributes:
        timeline: The target phones.
        candidates: Per slot, its candidates (``(None,)`` for a pause slot).
        pair_costs: (slots − 1, K, K) float64; entry [i, a, b] is the overlap cost of
            candidate a in slot i next to candidate b in slot i + 1; +inf where a or b
            is padding (K = the most candidates of any slot).
    """

    timeline: PhoneTimeline
    candidates: tuple[tuple[Physeme | None, ...], ...]
    pair_costs: torch.Tensor

    @property
    def sizes(self) -> tuple[int, ...]:
        """Candidates per slot."""
        return tuple(len(c) for c in self.candidates)

    def cost(self, choice: Sequence[int]) -> float:
        """Total cost of one candidate index per slot."""
        if len(choice) != len(self.candidates):
            raise ValueError(f"{len(self.candidates)} slots but {len(choice)} choices")
        if not choice or len(choice) == 1:
            return 0.0
        slots = torch.arange(len(choice) - 1)
        index = torch.tensor(list(choice))
        return float(self.pair_costs[slots, index[:-1], index[1:]].sum())

    def physemes(self, choice: Sequence[int]) -> tuple[Physeme | None, ...]:
        """The chosen physeme of each slot (None for pauses): what :func:`arrange` takes."""
        return tuple(self.candidates[i][c] for i, c in enumerate(choice))


@dataclasses.dataclass(frozen=True)
class Selection:
    """A choice of one candidate per slot and its cost."""

    choice: tuple[int, ...]
    cost: float


def _weights_vector(channel_weights: torch.Tensor | None, muscles: int) -> torch.Tensor:
    """(muscles + EXTRA_CHANNELS,) float32: d on the muscles (and jaw), 0 elsewhere."""
    full = torch.zeros(muscles + EXTRA_CHANNELS, dtype=torch.float32)
    if channel_weights is None:
        full[:muscles] = 1.0
        return full
    d = torch.as_tensor(channel_weights, dtype=torch.float32).reshape(-1)
    if d.shape[0] not in (muscles, muscles + 3):
        raise ValueError(
            f"channel_weights: {d.shape[0]} values; expected {muscles} (muscles) or "
            f"{muscles + 3} (muscles and jaw)"
        )
    if not torch.all(torch.isfinite(d)) or torch.any(d < 0):
        raise ValueError("channel_weights must be finite and >= 0")
    full[: d.shape[0]] = d
    return full


def build_problem(
    timeline: PhoneTimeline,
    candidates: Sequence[Sequence[Physeme | None]],
    *,
    channel_weights: torch.Tensor | None = None,
    options: ArrangeOptions | None = None,
    quadrature: int = 16,
    muscle_count: int | None = None,
) -> SelectionProblem:
    """Precomputes the pair costs of every candidate pair of neighbouring slots.

    Args:
        timeline: The target phones.
        candidates: Per slot its candidates, all with the slot's label; ``[None]`` (or
            an empty list) for a pause slot.
        channel_weights: d, (muscles,) or (muscles + 3,) (with the jaw), ≥ 0; default
            ones on the muscles.
        options: The lead clamp (as arrangement uses it).
        quadrature: Midpoint-rule points per overlap region.
        muscle_count: Needed only when every slot is a pause.

    Returns:
        The problem, ready for :func:`anneal`, :func:`exhaustive` or :func:`optimal`.

    Raises:
        ValueError: A slot without candidates, a label mismatch, or bad weights.
    """
    options = options if options is not None else ArrangeOptions()
    if len(candidates) != len(timeline):
        raise ValueError(f"{len(timeline)} slots but {len(candidates)} candidate lists")
    slots: list[tuple[Physeme | None, ...]] = []
    for i, group in enumerate(candidates):
        if timeline[i].phone.is_pause:
            slots.append((None,))
        elif not group:
            raise ValueError(f"slot {i} ({timeline[i].phone.value}) has no candidates")
        else:
            slots.append(tuple(group))
    placements = [
        [place_one(timeline, i, c, options.lead_clamp_fraction) for c in group]
        for i, group in enumerate(slots)
    ]
    muscles = {c.muscle_count for group in slots for c in group if c is not None}
    if muscle_count is not None:
        muscles.add(muscle_count)
    if len(muscles) != 1:
        raise ValueError(f"cannot tell the muscle count from the candidates: {sorted(muscles)}")
    (muscle,) = muscles
    d = _weights_vector(channel_weights, muscle)
    channels = muscle + EXTRA_CHANNELS
    widest = max(len(g) for g in slots)
    pair_costs = torch.full((max(0, len(slots) - 1), widest, widest), math.inf, dtype=torch.float64)
    banks = [SignalBank(group, channels) for group in placements]
    for i in range(len(slots) - 1):
        left, right = placements[i], placements[i + 1]
        cost = _pair_cost(left, right, banks[i], banks[i + 1], d, quadrature)
        pair_costs[i, : len(left), : len(right)] = cost
    return SelectionProblem(timeline=timeline, candidates=tuple(slots), pair_costs=pair_costs)


def _pair_cost(
    left: Sequence[Placement],
    right: Sequence[Placement],
    left_bank: SignalBank,
    right_bank: SignalBank,
    d: torch.Tensor,
    quadrature: int,
) -> torch.Tensor:
    """(K_left, K_right) float64 overlap costs across one boundary."""
    boundary = left[0].end_s
    nodes = (torch.arange(quadrature, dtype=torch.float64) + 0.5) / quadrature
    ka, kb = len(left), len(right)
    lead_out = torch.tensor([p.lead_out_s for p in left], dtype=torch.float64)
    lead_in = torch.tensor([p.lead_in_s for p in right], dtype=torch.float64)
    # Region A: left candidate a's lead-out over the right slot's body.
    times_a = boundary + lead_out[:, None] * nodes[None, :]  # (Ka, Q)
    a_on_a = left_bank.at(times_a)  # (Ka, Q, C)
    b_on_a = right_bank.at(times_a.reshape(1, -1).expand(kb, -1)).reshape(kb, ka, quadrature, -1)
    diff_a = (a_on_a[None] - b_on_a) * d  # (Kb, Ka, Q, C)
    cost_a = (diff_a.to(torch.float64) ** 2).sum(dim=(-1, -2)) * (lead_out / quadrature)[None, :]
    # Region B: right candidate b's lead-in over the left slot's body.
    times_b = boundary - lead_in[:, None] * nodes[None, :]  # (Kb, Q)
    b_on_b = right_bank.at(times_b)  # (Kb, Q, C)
    a_on_b = left_bank.at(times_b.reshape(1, -1).expand(ka, -1)).reshape(ka, kb, quadrature, -1)
    diff_b = (a_on_b - b_on_b[None]) * d  # (Ka, Kb, Q, C)
    cost_b = (diff_b.to(torch.float64) ** 2).sum(dim=(-1, -2)) * (lead_in / quadrature)[None, :]
    return cost_a.T + cost_b


def candidates_for(
    timeline: PhoneTimeline,
    library: Mapping[Phone, Sequence[Physeme]],
    *,
    max_candidates: int = 30,
) -> list[list[Physeme | None]]:
    """Per slot, up to ``max_candidates`` physemes of its phone (the library's order).

    Raises:
        ValueError: The library has no physeme of some phone of the timeline.
    """
    missing = sorted(
        {i.phone.value for i in timeline.intervals if not i.phone.is_pause}
        - {p.value for p, group in library.items() if group}
    )
    if missing:
        raise ValueError(f"no physemes for phone(s) {', '.join(missing)}")
    return [
        [None] if i.phone.is_pause else list(library[i.phone][:max_candidates])
        for i in timeline.intervals
    ]


def _tables(problem: SelectionProblem) -> list[list[list[float]]]:
    return [
        problem.pair_costs[i, : problem.sizes[i], : problem.sizes[i + 1]].tolist()
        for i in range(len(problem.sizes) - 1)
    ]


def exhaustive(problem: SelectionProblem) -> Selection:
    """The optimum by trying every combination (ties: the lexicographically first).

    Raises:
        ValueError: More than :data:`EXHAUSTIVE_LIMIT` combinations.
    """
    sizes = problem.sizes
    combinations = math.prod(sizes)
    if combinations > EXHAUSTIVE_LIMIT:
        raise ValueError(f"{combinations} combinations: too many to try them all")
    tables = _tables(problem)
    best: tuple[int, ...] = tuple(0 for _ in sizes)
    best_cost = math.inf
    for choice in itertools.product(*(range(k) for k in sizes)):
        cost = sum(tables[i][choice[i]][choice[i + 1]] for i in range(len(tables)))
        if cost < best_cost:
            best, best_cost = choice, cost
    return Selection(choice=best, cost=0.0 if not tables else best_cost)


def optimal(problem: SelectionProblem) -> Selection:
    """The exact optimum by dynamic programming over the chain (Viterbi), O(slots · K²)."""
    sizes = problem.sizes
    if len(sizes) == 1:
        return Selection(choice=(0,), cost=0.0)
    best = torch.zeros(sizes[0], dtype=torch.float64)
    back: list[torch.Tensor] = []
    for i in range(len(sizes) - 1):
        table = problem.pair_costs[i, : sizes[i], : sizes[i + 1]]
        total = best[:, None] + table
        best, arg = total.min(dim=0)
        back.append(arg)
    last = int(torch.argmin(best))
    choice = [last]
    for arg in reversed(back):
        choice.append(int(arg[choice[-1]]))
    choice.reverse()
    return Selection(choice=tuple(choice), cost=problem.cost(choice))


@dataclasses.dataclass(frozen=True)
class AnnealOptions:
    """The annealing schedule.

    Attributes:
        seed: Seed of the move generator (same seed, same problem → same result).
        sweeps: Moves per alternative candidate (the total is ``sweeps · Σ (K_i − 1)``).
        restarts: Independent runs from random starts; the best is kept.
        initial_temperature: Start temperature; default: the one at which a share
            ``initial_acceptance`` of the uphill moves from random states is accepted.
        initial_acceptance: See ``initial_temperature``.
        final_ratio: End temperature as a share of the start temperature.
    """

    seed: int = 0
    sweeps: int = 100
    restarts: int = 8
    initial_temperature: float | None = None
    initial_acceptance: float = 0.8
    final_ratio: float = 1e-5

    def __post_init__(self) -> None:
        if self.sweeps < 1 or self.restarts < 1:
            raise ValueError("sweeps and restarts must be >= 1")
        if not 0 < self.initial_acceptance < 1:
            raise ValueError(f"initial_acceptance must be in (0, 1), got {self.initial_acceptance}")
        if not 0 < self.final_ratio < 1:
            raise ValueError(f"final_ratio must be in (0, 1), got {self.final_ratio}")


def anneal(problem: SelectionProblem, options: AnnealOptions | None = None) -> Selection:
    """Simulated annealing over the choices (Metropolis, geometric cooling).

    Two kinds of move, each an O(1) update from the pair-cost table: set one slot to
    another candidate (four lookups), or set two neighbouring slots at once (six
    lookups; neighbours are coupled, and a joint move crosses barriers a single one
    cannot). Each restart ends with a descent over single slots and neighbouring pairs
    (best candidate, or best pair of candidates, given the rest) while that lowers the
    cost, so its result is a local optimum for both moves; the best of all restarts is
    returned. Same problem and seed, same result.

    Args:
        problem: From :func:`build_problem`.
        options: Seed and schedule.

    Returns:
        The best choice found and its cost.
    """
    options = options if options is not None else AnnealOptions()
    sizes = problem.sizes
    tables = _tables(problem)
    n = len(sizes)
    movable = [i for i, k in enumerate(sizes) if k > 1]
    if n == 1 or not movable:
        choice = tuple(0 for _ in sizes)
        return Selection(choice=choice, cost=problem.cost(choice))
    rng = np.random.default_rng(options.seed)
    steps = options.sweeps * sum(sizes[i] - 1 for i in movable)
    pairs = [i for i in range(n - 1) if sizes[i] > 1 and sizes[i + 1] > 1]

    def left_edge(state: list[int], i: int, value: int) -> float:
        return tables[i - 1][state[i - 1]][value] if i > 0 else 0.0

    def right_edge(state: list[int], i: int, value: int) -> float:
        return tables[i][value][state[i + 1]] if i < n - 1 else 0.0

    def delta(state: list[int], i: int, new: int) -> float:
        old = state[i]
        return (
            left_edge(state, i, new)
            - left_edge(state, i, old)
            + right_edge(state, i, new)
            - right_edge(state, i, old)
        )

    def pair_delta(state: list[int], i: int, a: int, b: int) -> float:
        old_a, old_b = state[i], state[i + 1]
        before = (
            left_edge(state, i, old_a) + tables[i][old_a][old_b] + right_edge(state, i + 1, old_b)
        )
        after = left_edge(state, i, a) + tables[i][a][b] + right_edge(state, i + 1, b)
        return after - before

    t0 = options.initial_temperature
    if t0 is None:
        t0 = _initial_temperature(sizes, movable, delta, rng, options.initial_acceptance)
    cooling = options.final_ratio ** (1.0 / max(1, steps - 1))
    best_choice: tuple[int, ...] | None = None
    best_cost = math.inf
    for _ in range(options.restarts):
        state = [int(rng.integers(k)) for k in sizes]
        cost = problem.cost(state)
        run_best, run_cost = list(state), cost
        joint = (rng.random(steps) < (0.5 if pairs else 0.0)).tolist()
        singles = rng.choice(np.asarray(movable), size=steps).tolist()
        doubles = rng.choice(np.asarray(pairs or [0]), size=steps).tolist()
        u1 = rng.random(steps).tolist()
        u2 = rng.random(steps).tolist()
        # Metropolis: accept an uphill change c when c < −T ln(u), u uniform in (0, 1].
        thresholds = (-np.log1p(-rng.random(steps))).tolist()
        temperature = t0
        for step in range(steps):
            if joint[step]:
                i = doubles[step]
                a = int(u1[step] * sizes[i])
                b = int(u2[step] * sizes[i + 1])
                change = pair_delta(state, i, a, b)
                if change <= 0 or change < thresholds[step] * temperature:
                    state[i], state[i + 1] = a, b
                    cost += change
            else:
                i = singles[step]
                k = sizes[i]
                # Another candidate, uniformly among the k − 1 alternatives.
                new = (state[i] + 1 + int(u1[step] * (k - 1))) % k
                change = delta(state, i, new)
                if change <= 0 or change < thresholds[step] * temperature:
                    state[i] = new
                    cost += change
            if cost < run_cost:
                run_best, run_cost = list(state), cost
            temperature *= cooling
        state = _descend(run_best, sizes, movable, pairs, delta, pair_delta)
        final = problem.cost(state)
        if final < best_cost:
            best_choice, best_cost = tuple(state), final
    assert best_choice is not None
    return Selection(choice=best_choice, cost=best_cost)


def _descend(
    state: list[int],
    sizes: Sequence[int],
    movable: Sequence[int],
    pairs: Sequence[int],
    delta: Callable[[list[int], int, int], float],
    pair_delta: Callable[[list[int], int, int, int], float],
) -> list[int]:
    """Best single-slot and neighbouring-pair changes while they lower the cost."""
    state = list(state)
    improved = True
    while improved:
        improved = False
        for i in movable:
            changes = [delta(state, i, c) for c in range(sizes[i])]
            c = int(np.argmin(changes))
            if changes[c] < -1e-15:
                state[i] = c
                improved = True
        for i in pairs:
            joint = np.array(
                [[pair_delta(state, i, a, b) for b in range(sizes[i + 1])] for a in range(sizes[i])]
            )
            a, b = np.unravel_index(int(np.argmin(joint)), joint.shape)
            if joint[a, b] < -1e-15:
                state[i], state[i + 1] = int(a), int(b)
                improved = True
    return state


def _initial_temperature(
    sizes: Sequence[int],
    movable: Sequence[int],
    delta: Callable[[list[int], int, int], float],
    rng: np.random.Generator,
    acceptance: float,
) -> float:
    """The temperature at which ``acceptance`` of random uphill moves would be accepted."""
    uphill = []
    for _ in range(200):
        state = [int(rng.integers(k)) for k in sizes]
        i = int(rng.choice(np.asarray(movable)))
        new = (state[i] + 1 + int(rng.integers(sizes[i] - 1))) % sizes[i]
        change = delta(state, i, new)
        if change > 0:
            uphill.append(change)
    if not uphill:
        return 1.0
    return float(np.mean(uphill)) / -math.log(acceptance)


def select_physemes(
    timeline: PhoneTimeline,
    library: Mapping[Phone, Sequence[Physeme]],
    *,
    channel_weights: torch.Tensor | None = None,
    max_candidates: int = 30,
    anneal_options: AnnealOptions | None = None,
    arrange_options: ArrangeOptions | None = None,
) -> tuple[tuple[Physeme | None, ...], Selection]:
    """Chooses one physeme per slot from a library by annealing (the whole selection step).

    Args:
        timeline: The target phones.
        library: Physemes by phone (e.g. :func:`physeme.physemes.by_phone` of the current
            set); the first ``max_candidates`` of each phone are candidates.
        channel_weights: d of the cost (see :func:`build_problem`).
        max_candidates: Candidates per slot at most.
        anneal_options: Seed and schedule.
        arrange_options: The lead clamp, as the arrangement will use it.

    Returns:
        ``(choices, selection)``: the choices go to :func:`~physeme.synth.arrange.arrange`.

    Raises:
        ValueError: The library lacks a phone of the timeline.
    """
    problem = build_problem(
        timeline,
        candidates_for(timeline, library, max_candidates=max_candidates),
        channel_weights=channel_weights,
        options=arrange_options,
    )
    selection = anneal(problem, anneal_options)
    return problem.physemes(selection.choice), selection
