"""Expression: add captured expression activations (a smile, a frown) to speech.

Muscle activations add (the model is linear in them, see DESIGN §3), so an expression
solved from a capture is added to the speech signal and the sum clamped to the valid
range [0, 1]; the simulation then produces both at once, no re-arrangement needed.
"""

from __future__ import annotations

import torch


def add_expression(
    activations: torch.Tensor,
    expression: torch.Tensor,
    gain: float | torch.Tensor = 1.0,
) -> torch.Tensor:
    """Speech plus expression, clamped to [0, 1].

    Args:
        activations: (N, muscles) speech activations.
        expression: (muscles,) a held expression, or (N, muscles) an expression signal.
        gain: Scalar, or (N,) an envelope over time (e.g. to fade the expression in).

    Returns:
        (N, muscles) ``clamp(activations + gain · expression, 0, 1)``, the dtype of
        ``activations``.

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
    return (activations + g * expr).clamp(0.0, 1.0)
