"""Expression: add captured expression activations (a smile, a frown) to speech.

Muscle activations add (the model is linear in them, see DESIGN §3), so an expression
solved from a capture is added to the speech signal and the sum clamped to each
muscle's range ([0, 1], or [−t, 1 − t] for a muscle with resting tone t: the model's
``activation_lower``/``activation_upper``); the simulation then produces both at once,
no re-arrangement needed.
"""

from __future__ import annotations

import torch

from physeme.model.spec import base_name, enclosing_names


def add_expression(
    activations: torch.Tensor,
    expression: torch.Tensor,
    gain: float | torch.Tensor = 1.0,
    lower: torch.Tensor | None = None,
    upper: torch.Tensor | None = None,
) -> torch.Tensor:
    """Speech plus expression, clamped to each muscle's range.

    Args:
        activations: (N, muscles) speech activations.
        expression: (muscles,) a held expression, or (N, muscles) an expression signal.
        gain: Scalar, or (N,) an envelope over time (e.g. to fade the expression in).
        lower, upper: (muscles,) the range of each activation (the model's
            ``activation_lower``/``activation_upper``); None: 0 and 1.

    Returns:
        (N, muscles) ``clamp(activations + gain · expression, lower, upper)``, the dtype
        of ``activations``.

    Raises:
        ValueError: The shapes do not match.
    """
    if activations.ndim != 2:
        raise ValueError(f"activations: expected (N, muscles), got {tuple(activations.shape)}")
    samples, muscles = activations.shape
    expr = torch.as_tensor(expression, dtype=activations.dtype)
    if expr.shape not in ((muscles,), (samples, muscles)):
        raise ValueError(
            f"expression: expected ({muscles},) or ({samples}, {muscles}), got {tuple(expr.shape)}"
        )
    g = torch.as_tensor(gain, dtype=activations.dtype)
    if g.ndim == 1:
        if g.shape[0] != samples:
            raise ValueError(f"gain: expected ({samples},), got {tuple(g.shape)}")
        g = g[:, None]
    elif g.ndim != 0:
        raise ValueError(f"gain: expected a scalar or ({samples},), got {tuple(g.shape)}")
    low = torch.zeros(muscles) if lower is None else torch.as_tensor(lower)
    high = torch.ones(muscles) if upper is None else torch.as_tensor(upper)
    if low.shape != (muscles,) or high.shape != (muscles,):
        raise ValueError(f"lower and upper: expected ({muscles},) each")
    low, high = low.to(activations.dtype), high.to(activations.dtype)
    return torch.minimum(torch.maximum(activations + g * expr, low), high)


#: Generated expressions: activation per muscle (base name, both sides, every
#: fascicle), for the muscle set of the generated face and of the imported faces.
EXPRESSION_PRESETS: dict[str, dict[str, float]] = {
    "smile": {
        "zygomaticus_major": 0.55,
        "zygomaticus_minor": 0.2,
        "levator_anguli_oris": 0.2,
        "risorius": 0.15,
        "orbicularis_oculi": 0.15,
    },
    "frown": {
        "depressor_anguli_oris": 0.5,
        "corrugator": 0.45,
        "mentalis": 0.25,
        "platysma": 0.15,
        "procerus": 0.3,
    },
    "surprise": {"frontalis": 0.6, "levator_labii_superioris": 0.1},
}


def _names_of(muscle: str) -> set[str]:
    """What an expression may call a model's muscle: its own name, the fascicle and the
    whole muscle it is a part of, each with and without its side (an ICT model drives
    ``zygomaticus_major_3_1_l``: ``zygomaticus_major_3_l`` names it with the other part
    of its fascicle, ``zygomaticus_major_l`` and ``zygomaticus_major`` with the fan's
    other fascicles)."""
    return {n for enclosing in enclosing_names(muscle) for n in (enclosing, base_name(enclosing))}


def expression_vector(
    expression: str | dict[str, float], muscle_names: list[str] | tuple[str, ...]
) -> torch.Tensor:
    """(muscles,) float64 activations of a named preset or a {muscle: activation} mapping.

    A mapping may name muscles exactly (``zygomaticus_major_l``) or by their base name
    (``zygomaticus_major``: both sides); on a model driven in fascicles
    (``zygomaticus_major_3_l``) a muscle's name sets all of its fascicles, a fascicle's
    name only that one. A preset uses those of its muscles the model has.

    Raises:
        ValueError: Unknown preset, a name that matches no muscle, or a value outside
            [−1, 1] (a change of activation, as fit-shape reports it).
    """
    if isinstance(expression, str):
        if expression not in EXPRESSION_PRESETS:
            raise ValueError(
                f"unknown expression {expression!r}; presets: {', '.join(EXPRESSION_PRESETS)}"
            )
        mapping = EXPRESSION_PRESETS[expression]
    else:
        mapping = expression
    preset = isinstance(expression, str)
    vector = torch.zeros(len(muscle_names), dtype=torch.float64)
    names_of = [_names_of(m) for m in muscle_names]
    for name, value in mapping.items():
        # A fitted expression is a change from the neutral face, which may relax a
        # muscle below its resting tone: negative; add_expression clamps the sum.
        if not -1.0 <= float(value) <= 1.0:
            raise ValueError(f"expression activation of {name} is {value}; expected [-1, 1]")
        hits = [i for i, names in enumerate(names_of) if name in names]
        if not hits and not preset:  # a preset uses the muscles a model has
            raise ValueError(f"expression names muscle {name!r}, which the model does not have")
        vector[hits] = float(value)
    if not bool(vector.any()):
        raise ValueError(f"the model has none of the muscles of expression {expression!r}")
    return vector
