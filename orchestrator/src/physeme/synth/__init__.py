"""Synthesis, signal side: arrange, select, blend physemes; head motion; expression.

* :func:`arrange` (:class:`ArrangeOptions`, :class:`BlendedSignal`): one physeme per
  slot of a target timeline → time-scaled, lead-clamped, C¹-weighted blend;
* :func:`select_physemes` — or step by step :func:`build_problem`, :func:`anneal`
  (:class:`AnnealOptions`), :func:`exhaustive`, :func:`optimal` — choose the physemes
  that overlap best;
* :func:`head_poses`: integrate the blended head velocities;
* :func:`add_expression`: speech + expression, clamped.

Forward simulation of the result is not part of this package.
"""

from physeme.synth.arrange import (
    ArrangeOptions,
    BlendedSignal,
    Placement,
    arrange,
    place,
    placement_weights,
    sample_times,
    smoothstep,
)
from physeme.synth.expression import add_expression
from physeme.synth.head import head_poses
from physeme.synth.select import (
    AnnealOptions,
    Selection,
    SelectionProblem,
    anneal,
    build_problem,
    candidates_for,
    exhaustive,
    optimal,
    select_physemes,
)

__all__ = [
    "AnnealOptions",
    "ArrangeOptions",
    "BlendedSignal",
    "Placement",
    "Selection",
    "SelectionProblem",
    "add_expression",
    "anneal",
    "arrange",
    "build_problem",
    "candidates_for",
    "exhaustive",
    "head_poses",
    "optimal",
    "place",
    "placement_weights",
    "sample_times",
    "select_physemes",
    "smoothstep",
]
