"""Errors of the alignment package; all are :class:`~physeme.errors.PhysemeError`."""

from __future__ import annotations

from collections.abc import Sequence

from physeme.errors import PhysemeError


class LabelError(PhysemeError):
    """A phone label, a timeline or a label file is malformed (the message says where)."""


class UnknownPhoneError(LabelError):
    """A label is not a phone of the CMU/ARPAbet, TIMIT or Festival radio sets, nor a pause.

    Attributes:
        label: The label as it was read.
    """

    def __init__(self, label: str, where: str = "") -> None:
        self.label = label
        at = f" ({where})" if where else ""
        super().__init__(
            f"unknown phone label {label!r}{at}: expected an ARPAbet/Festival radio phone "
            "(e.g. 'ah', 'AH0', 'ax') or a pause ('pau', 'sil', '<sil>', 'h#', '')"
        )


class AlignmentError(PhysemeError):
    """Forced alignment could not be done for this audio and transcript."""


class OutOfVocabularyError(AlignmentError):
    """Transcript words that the pronunciation dictionary does not know.

    Attributes:
        words: The unknown words, in transcript order, without repeats.
    """

    def __init__(self, words: Sequence[str]) -> None:
        self.words = tuple(words)
        super().__init__(
            "words not in the pronunciation dictionary: "
            + ", ".join(repr(w) for w in self.words)
            + " (spell numbers out as words, or give the words' ARPAbet pronunciations, "
            "e.g. 'physeme': 'F IH Z IY M')"
        )
