"""Figure of one generated speech take: waveform, key muscles, jaw, phone boundaries.

Uses matplotlib's object API on an Agg canvas (as :mod:`physeme.capture.plot`), so it
never touches pyplot's global state or needs a display.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Final

import numpy as np
import soundfile  # type: ignore[import-untyped]
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from physeme.capture.speech.generate import SpeechTake

KEY_MUSCLES: Final = (
    "orbicularis_oris_marginal_upper_l",
    "orbicularis_oris_marginal_lower_l",
    "orbicularis_oris_peripheral_upper_l",
    "mentalis_l",
    "risorius_l",
    "zygomaticus_major_l",
    "buccinator_l",
    "depressor_labii_inferioris_l",
)
"""Muscles drawn by default (left side; the right is the same)."""


def _phone_boundaries(ax: Axes, take: SpeechTake, label: bool) -> None:
    for interval in take.timeline.intervals:
        ax.axvline(interval.start_s, color="0.6", lw=0.6, ls=":")
        if label:
            ax.text(
                0.5 * (interval.start_s + interval.end_s),
                1.02,
                interval.phone.value,
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=9,
            )


def plot_speech_take(
    take: SpeechTake,
    path: Path | str,
    *,
    muscles: Sequence[str] = KEY_MUSCLES,
    dpi: int = 100,
) -> Path:
    """Writes a PNG: the waveform, key muscles' activations and the jaw, with the phones.

    Args:
        take: The take to draw.
        path: The .png file to write.
        muscles: Muscles to draw (names of ``take.muscle_names``).
        dpi: Resolution.

    Returns:
        ``path``.

    Raises:
        ValueError: A muscle is not one of the take's.
    """
    path = Path(path)
    missing = [m for m in muscles if m not in take.muscle_names]
    if missing:
        raise ValueError(f"no such muscles in take {take.name}: {missing}")
    times = take.times_s()
    figure = Figure(figsize=(11, 8), layout="constrained")
    FigureCanvasAgg(figure)
    wave_ax, act_ax, jaw_ax = figure.subplots(
        3, 1, sharex=True, gridspec_kw={"height_ratios": [1, 3, 1.5]}
    )
    samples, rate = soundfile.read(str(take.audio_path), dtype="float32", always_2d=False)
    wave_ax.plot(np.arange(len(samples)) / rate, samples, lw=0.4, color="0.3")
    wave_ax.set_ylabel("audio")
    wave_ax.set_title(
        f"{take.name}: “{take.transcript}” — {take.n_frames} frames at {take.rate_hz:g} Hz,"
        f" {take.rate_wpm} wpm",
        pad=18,
    )
    _phone_boundaries(wave_ax, take, label=True)
    for muscle in muscles:
        column = take.muscle_names.index(muscle)
        act_ax.plot(times, take.activations[:, column], lw=1.2, label=muscle.removesuffix("_l"))
    act_ax.set_ylabel("activation")
    act_ax.set_ylim(-0.02, 1.0)
    act_ax.legend(loc="upper right", fontsize="small", ncols=2)
    _phone_boundaries(act_ax, take, label=False)
    jaw_ax.plot(times, take.jaw[:, 0], color="k", lw=1.2, label="opening (deg)")
    jaw_ax.plot(times, take.jaw[:, 1], color="tab:brown", lw=1.0, label="condyle slide (mm)")
    jaw_ax.set_ylabel("jaw")
    jaw_ax.set_xlabel("time (s)")
    jaw_ax.legend(loc="upper right", fontsize="small")
    _phone_boundaries(jaw_ax, take, label=False)
    for ax in (wave_ax, act_ax, jaw_ax):
        ax.grid(alpha=0.25)
        ax.set_xlim(0.0, take.duration_s)
    figure.savefig(path, dpi=dpi, format="png")
    return path
