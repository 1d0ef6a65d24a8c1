"""How well two phone timelines of the same audio agree: boundary agreement within a tolerance."""

from __future__ import annotations

from difflib import SequenceMatcher

from pydantic import BaseModel, ConfigDict

from physeme.align.phones import PhoneTimeline


class BoundaryAgreement(BaseModel):
    """How many reference boundaries a hypothesis reproduces within a tolerance."""

    model_config = ConfigDict(frozen=True)

    matched: int
    """Reference boundaries with a hypothesis boundary within ``tolerance_s``."""
    total: int
    """Reference boundaries: the end of every reference interval but the last."""
    tolerance_s: float
    """The tolerance, seconds."""
    mean_abs_error_s: float
    """Mean |hypothesis − reference| over the paired boundaries, seconds (0 if none)."""

    @property
    def fraction(self) -> float:
        """``matched / total``; 1 when the reference has no boundaries."""
        return self.matched / self.total if self.total else 1.0


def boundary_agreement(
    hypothesis: PhoneTimeline, reference: PhoneTimeline, tolerance_s: float = 0.03
) -> BoundaryAgreement:
    """Compares the phone end times of two timelines of the same audio.

    The two phone sequences (Festival codes, pauses merged, as timelines hold them) are
    matched with :class:`difflib.SequenceMatcher`; a reference boundary (the end of a
    reference interval other than the last) is paired with the end of the hypothesis
    interval its phone is matched to. An unpaired reference boundary (a phone or pause
    only the reference has) counts as a miss.

    Args:
        hypothesis: The timeline under test, e.g. :func:`~physeme.align.align`'s.
        reference: The timeline taken as right.
        tolerance_s: Largest |difference| that counts as agreeing, seconds.

    Returns:
        The counts and the mean error of the paired boundaries.
    """
    hyp, ref = hypothesis.intervals, reference.intervals
    matcher = SequenceMatcher(None, hypothesis.phones, reference.phones, autojunk=False)
    errors = []
    for block in matcher.get_matching_blocks():
        for offset in range(block.size):
            j = block.b + offset
            if j < len(ref) - 1:
                errors.append(abs(hyp[block.a + offset].end_s - ref[j].end_s))
    matched = sum(1 for error in errors if error <= tolerance_s)
    return BoundaryAgreement(
        matched=matched,
        total=len(ref) - 1,
        tolerance_s=tolerance_s,
        mean_abs_error_s=sum(errors) / len(errors) if errors else 0.0,
    )
