"""MarkerTake: validation, immutability, gap and jitter statistics."""

from __future__ import annotations

import numpy as np
import pytest
from physeme.capture import MarkerTake


def test_missing_fractions(small_take: MarkerTake) -> None:
    assert small_take.n_frames == 40 and small_take.n_markers == 5
    assert small_take.missing_fraction() == pytest.approx(6 / 200)
    np.testing.assert_allclose(
        small_take.missing_fraction_per_marker(), [1 / 40, 4 / 40, 0, 0, 1 / 40]
    )
    assert small_take.duration_s == pytest.approx(40 / 120)
    assert small_take.times_s()[-1] == pytest.approx(39 / 120)


def test_positions_are_read_only_and_partial_samples_become_missing() -> None:
    positions = np.zeros((3, 2, 3))
    positions[1, 0, 2] = np.nan
    take = MarkerTake(positions=positions, marker_names=("a", "b"), rate_hz=100.0)
    assert np.isnan(take.positions[1, 0]).all()
    assert not np.isnan(positions[1, 0, :2]).any()  # the caller's array is untouched
    with pytest.raises(ValueError):
        take.positions[0, 0, 0] = 1.0


@pytest.mark.parametrize(
    ("shape", "names", "rate"),
    [
        ((3, 2), ("a", "b"), 100.0),
        ((3, 2, 3), ("a",), 100.0),
        ((3, 2, 3), ("a", "a"), 100.0),
        ((3, 2, 3), ("a", "b"), 0.0),
    ],
)
def test_invalid_takes_are_refused(
    shape: tuple[int, ...], names: tuple[str, ...], rate: float
) -> None:
    with pytest.raises(ValueError):
        MarkerTake(positions=np.zeros(shape), marker_names=names, rate_hz=rate)


def test_jitter_of_white_noise_is_sqrt18_sigma() -> None:
    sigma = 0.2
    rng = np.random.default_rng(3)
    positions = 500.0 + rng.normal(scale=sigma, size=(20000, 2, 3))
    positions[::7, 1] = np.nan  # gaps only remove triples
    take = MarkerTake(positions=positions, marker_names=("a", "b"), rate_hz=120.0)
    np.testing.assert_allclose(take.jitter_mm(), np.sqrt(18) * sigma, rtol=0.03)


def test_jitter_is_nan_without_three_consecutive_samples() -> None:
    positions = np.ones((6, 1, 3))
    positions[2::3] = np.nan
    take = MarkerTake(positions=positions, marker_names=("a",), rate_hz=10.0)
    assert np.isnan(take.jitter_mm()).all()


def test_infinite_positions_are_refused() -> None:
    positions = np.zeros((2, 1, 3))
    positions[1, 0, 0] = np.inf
    with pytest.raises(ValueError, match="not infinite"):
        MarkerTake(positions=positions, marker_names=("a",), rate_hz=100.0)
