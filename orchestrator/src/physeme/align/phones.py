"""Phone codes, phone intervals and phone timelines: the one definition Physeme uses.

Every part that deals with phones in time (capture import, physeme extraction, synthesis,
the aligner and the label-file readers) uses the types of this module.

**Phone set.** The Festival "radio" codes, i.e. lowercase ARPAbet without stress digits,
reduced to the 39 phones of the CMU dictionary (the phones the bundled pocketsphinx en-us
model knows) plus ``pau`` for every kind of silence or non-speech. :func:`to_phone` maps
labels from other sets onto it:

* CMU / pocketsphinx: case and stress digits are dropped (``AH0`` → ``ah``);
* Festival radio / TIMIT extras: ``ax`` → ``ah``, ``axr`` → ``er``, ``ix`` → ``ih``,
  ``ux`` → ``uw``, ``hv`` → ``hh``, ``el`` → ``l``, ``em`` → ``m``, ``en`` → ``n``,
  ``nx`` → ``n``, ``dx`` (flap) → ``d``;
* pauses and fillers → ``pau``: ``pau``, ``h#``, ``brth``, ``sil``, ``SIL``, ``<sil>``,
  ``<s>``, ``</s>``, ``sp``, ``spn``, ``epi``, ``silence``, the empty label, and every
  filler written ``+NOISE+``, ``[NOISE]`` or ``<...>``;
* HTK context-dependent labels keep their centre phone (``k-ae+t`` → ``ae``).

**Times** are seconds from the start of the recording, as floats.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Iterable
from typing import NamedTuple

from pydantic import (
    BaseModel,
    ConfigDict,
    RootModel,
    ValidationError,
    field_validator,
    model_validator,
)

from physeme.align.errors import LabelError, UnknownPhoneError

#: Two boundaries closer than this (seconds) are the same boundary; a gap longer than this
#: between two intervals of a timeline becomes a pause.
BOUNDARY_TOLERANCE_S = 1e-6


class Phone(enum.StrEnum):
    """A phone code of the Festival radio set as Physeme reduces it (see the module docs)."""

    AA = "aa"
    AE = "ae"
    AH = "ah"
    AO = "ao"
    AW = "aw"
    AY = "ay"
    B = "b"
    CH = "ch"
    D = "d"
    DH = "dh"
    EH = "eh"
    ER = "er"
    EY = "ey"
    F = "f"
    G = "g"
    HH = "hh"
    IH = "ih"
    IY = "iy"
    JH = "jh"
    K = "k"
    L = "l"
    M = "m"
    N = "n"
    NG = "ng"
    OW = "ow"
    OY = "oy"
    P = "p"
    R = "r"
    S = "s"
    SH = "sh"
    T = "t"
    TH = "th"
    UH = "uh"
    UW = "uw"
    V = "v"
    W = "w"
    Y = "y"
    Z = "z"
    ZH = "zh"
    PAU = "pau"

    @property
    def is_pause(self) -> bool:
        """Whether this is the pause (silence, breath, noise)."""
        return self is Phone.PAU


_ALIASES: dict[str, Phone] = {
    "ax": Phone.AH,
    "axr": Phone.ER,
    "ix": Phone.IH,
    "ux": Phone.UW,
    "hv": Phone.HH,
    "el": Phone.L,
    "em": Phone.M,
    "en": Phone.N,
    "nx": Phone.N,
    "dx": Phone.D,
}
_PAUSES = frozenset(
    {"", "pau", "h#", "brth", "sil", "sp", "spn", "epi", "silence", "#", "noise", "breath"}
)
_FILLER = re.compile(r"\+.*\+|\[.*\]|<.*>")
_CONTEXT = re.compile(r"(?:[^-+]+-)?([^-+]+)(?:\+[^-+]+)?")
_STRESS = re.compile(r"([a-z]+)[0-2]")


def to_phone(label: str, where: str = "") -> Phone:
    """Maps a phone label of any supported set to its :class:`Phone` (see the module docs).

    Args:
        label: The label as written in a file or by a recognizer, e.g. ``"AH0"``, ``"ax"``,
            ``"<sil>"``, ``"k-ae+t"``.
        where: Where the label came from (file and line), for the error message.

    Returns:
        The phone code.

    Raises:
        UnknownPhoneError: The label is none of the above.
    """
    text = label.strip()
    if _FILLER.fullmatch(text):
        return Phone.PAU
    code = text.lower()
    if code in _PAUSES:
        return Phone.PAU
    context = _CONTEXT.fullmatch(code)
    if context is not None:
        code = context.group(1)
    stress = _STRESS.fullmatch(code)
    if stress is not None:
        code = stress.group(1)
    if code in _PAUSES:
        return Phone.PAU
    if code in _ALIASES:
        return _ALIASES[code]
    try:
        return Phone(code)
    except ValueError:
        raise UnknownPhoneError(label, where) from None


class Label(NamedTuple):
    """One labelled interval as a file holds it, before its label is mapped to a phone."""

    text: str
    """The label, verbatim."""
    start_s: float
    """Start, seconds."""
    end_s: float
    """End, seconds."""


class PhoneInterval(BaseModel):
    """One phone over the half-open time interval ``[start_s, end_s)``, seconds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    phone: Phone
    start_s: float
    end_s: float

    @model_validator(mode="after")
    def _check_times(self) -> PhoneInterval:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise ValueError(f"times must be finite, got [{self.start_s}, {self.end_s})")
        if self.start_s < 0.0:
            raise ValueError(f"start_s must be >= 0, got {self.start_s}")
        if not self.end_s > self.start_s:
            raise ValueError(
                f"{self.phone.value}: end_s ({self.end_s}) must be after start_s ({self.start_s})"
            )
        return self

    @property
    def duration_s(self) -> float:
        """Length of the interval, seconds."""
        return self.end_s - self.start_s


class PhoneTimeline(RootModel[tuple[PhoneInterval, ...]]):
    """A contiguous sequence of phones covering ``[start_s, end_s)``.

    Validation (on construction and on loading JSON) keeps the one normal form every
    consumer can rely on:

    * at least one interval; intervals sorted by time and not overlapping (a boundary may
      be off by :data:`BOUNDARY_TOLERANCE_S`; it is snapped to the previous end);
    * contiguous: a gap between two intervals becomes a ``pau`` interval;
    * adjacent pauses are merged into one (a pause is one pause, of any length).

    JSON is a list of ``{"phone": "ah", "start_s": 0.21, "end_s": 0.27}``, pauses included:
    ``timeline.model_dump_json()`` and ``PhoneTimeline.model_validate_json(text)``.
    """

    model_config = ConfigDict(frozen=True)

    @field_validator("root")
    @classmethod
    def _normalize(cls, intervals: tuple[PhoneInterval, ...]) -> tuple[PhoneInterval, ...]:
        if not intervals:
            raise ValueError("a phone timeline needs at least one interval")
        out: list[PhoneInterval] = []
        for index, interval in enumerate(intervals):
            if out:
                previous = out[-1]
                gap = interval.start_s - previous.end_s
                if gap < -BOUNDARY_TOLERANCE_S:
                    raise ValueError(
                        f"interval {index} ({interval.phone.value} at {interval.start_s:.6f} s) "
                        f"starts before interval {index - 1} ({previous.phone.value}) ends at "
                        f"{previous.end_s:.6f} s: intervals must be sorted and not overlap"
                    )
                if gap <= BOUNDARY_TOLERANCE_S:
                    if interval.end_s - previous.end_s <= BOUNDARY_TOLERANCE_S:
                        raise ValueError(
                            f"interval {index} ({interval.phone.value}) is empty after snapping "
                            f"its start to {previous.end_s:.6f} s"
                        )
                    interval = interval.model_copy(update={"start_s": previous.end_s})
                else:
                    _append(
                        out,
                        PhoneInterval(
                            phone=Phone.PAU, start_s=previous.end_s, end_s=interval.start_s
                        ),
                    )
            _append(out, interval)
        return tuple(out)

    @classmethod
    def from_labels(cls, labels: Iterable[Label], where: str = "") -> PhoneTimeline:
        """Builds a timeline from labelled intervals, mapping each label with :func:`to_phone`.

        Args:
            labels: Intervals in time order; gaps become pauses.
            where: Where they came from (a file name), for error messages.

        Returns:
            The validated timeline.

        Raises:
            UnknownPhoneError: A label is not a phone.
            LabelError: The intervals are empty, overlap, or have non-positive lengths.
        """
        prefix = f"{where}: " if where else ""
        intervals = []
        for index, label in enumerate(labels):
            phone = to_phone(label.text, f"{where} interval {index + 1}".strip())
            try:
                intervals.append(
                    PhoneInterval(phone=phone, start_s=label.start_s, end_s=label.end_s)
                )
            except ValidationError as err:
                raise LabelError(f"{prefix}interval {index + 1}: {_message(err)}") from None
        try:
            return cls(tuple(intervals))
        except ValidationError as err:
            raise LabelError(f"{prefix}{_message(err)}") from None

    @property
    def intervals(self) -> tuple[PhoneInterval, ...]:
        """The intervals, in time order, pauses included."""
        return self.root

    @property
    def phones(self) -> tuple[Phone, ...]:
        """The phone of each interval, in time order, pauses included."""
        return tuple(interval.phone for interval in self.root)

    @property
    def start_s(self) -> float:
        """Start of the first interval, seconds."""
        return self.root[0].start_s

    @property
    def end_s(self) -> float:
        """End of the last interval, seconds."""
        return self.root[-1].end_s

    @property
    def duration_s(self) -> float:
        """``end_s - start_s``, seconds."""
        return self.end_s - self.start_s

    def __len__(self) -> int:
        return len(self.root)

    def __getitem__(self, index: int) -> PhoneInterval:
        return self.root[index]


def _append(out: list[PhoneInterval], interval: PhoneInterval) -> None:
    """Appends ``interval``, merging it into the previous one when both are pauses."""
    if out and out[-1].phone.is_pause and interval.phone.is_pause:
        out[-1] = out[-1].model_copy(update={"end_s": interval.end_s})
    else:
        out.append(interval)


def _message(err: ValidationError) -> str:
    """The first message of a pydantic error, without pydantic's framing."""
    message = str(err.errors()[0]["msg"])
    return message.removeprefix("Value error, ")
