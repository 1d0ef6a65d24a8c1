"""Boundary agreement between two timelines."""

from __future__ import annotations

import pytest
from physeme.align import Label, PhoneTimeline, boundary_agreement


def _timeline(*rows: tuple[str, float, float]) -> PhoneTimeline:
    return PhoneTimeline.from_labels([Label(*row) for row in rows])


def test_identical_timelines_agree_fully() -> None:
    t = _timeline(("pau", 0, 0.2), ("hh", 0.2, 0.3), ("iy", 0.3, 0.5))
    agreement = boundary_agreement(t, t)
    assert (agreement.matched, agreement.total, agreement.fraction) == (2, 2, 1.0)
    assert agreement.mean_abs_error_s == 0.0


def test_tolerance_and_unmatched_reference_phones() -> None:
    reference = _timeline(
        ("pau", 0, 0.2),
        ("hh", 0.2, 0.3),
        ("iy", 0.3, 0.5),
        ("pau", 0.5, 0.6),
        ("t", 0.6, 0.7),
        ("pau", 0.7, 0.8),
    )
    # iy ends 40 ms late; no pause between iy and t.
    hypothesis = _timeline(
        ("pau", 0, 0.21),
        ("hh", 0.21, 0.3),
        ("iy", 0.3, 0.64),
        ("t", 0.64, 0.7),
        ("pau", 0.7, 0.8),
    )
    agreement = boundary_agreement(hypothesis, reference, tolerance_s=0.03)
    # Reference boundaries: pau|hh ok (10 ms), hh|iy ok, iy|pau off by 140 ms, pau|t unpaired,
    # t|pau ok.
    assert (agreement.matched, agreement.total) == (3, 5)
    assert agreement.fraction == pytest.approx(0.6)
    assert boundary_agreement(hypothesis, reference, tolerance_s=0.2).matched == 4


def test_single_interval_reference_has_no_boundaries() -> None:
    t = _timeline(("pau", 0, 1))
    assert boundary_agreement(t, t).fraction == 1.0
