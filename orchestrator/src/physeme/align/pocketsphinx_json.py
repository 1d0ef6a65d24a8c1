"""pocketsphinx's JSON alignments (``pocketsphinx -phone_align yes align AUDIO TEXT``).

One JSON object per utterance, one per line when there are several::

    {"b": 0.0, "d": 2.99, "p": 1.0, "t": "he was", "w": [
        {"b": 0.0, "d": 0.21, "p": 0.98, "t": "<sil>", "w": [{"b": 0.0, "d": 0.21, "t": "SIL"}]},
        {"b": 0.21, "d": 0.12, "p": 0.99, "t": "he", "w": [
            {"b": 0.21, "d": 0.06, "t": "HH"}, {"b": 0.27, "d": 0.06, "t": "IY"}]}]}

``b`` is the start and ``d`` the duration in seconds, ``t`` the text, ``p`` a posterior
probability, ``w`` the children (words of an utterance, phones of a word). Only files with
the phone level (the nested ``w`` of each word) give phones.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationError

from physeme.align.errors import LabelError
from physeme.align.phones import Label, PhoneTimeline


class SphinxSegment(BaseModel):
    """One entry of a pocketsphinx JSON alignment: an utterance, a word or a phone."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    b: float
    """Start, seconds."""
    d: float
    """Duration, seconds."""
    t: str
    """Text: the words, the word (``was(2)`` for a variant) or the phone (``AH``)."""
    p: float | None = None
    """Posterior probability, if given."""
    w: list[SphinxSegment] | None = None
    """Children: words of an utterance, phones of a word; absent at the lowest level."""


def read_pocketsphinx_utterances(path: Path | str) -> list[SphinxSegment]:
    """Reads every utterance of a pocketsphinx JSON alignment file (one object per line).

    Args:
        path: The ``.json`` file.

    Returns:
        The utterances in file order.

    Raises:
        LabelError: The file cannot be read or a line is not a pocketsphinx alignment.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise LabelError(f"cannot read pocketsphinx alignment {path}: {err}") from None
    utterances = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            utterances.append(SphinxSegment.model_validate(json.loads(line)))
        except (json.JSONDecodeError, ValidationError) as err:
            raise LabelError(
                f"{path}:{number}: not a pocketsphinx JSON alignment ({err})"
            ) from None
    if not utterances:
        raise LabelError(f"{path}: no utterances")
    return utterances


def read_pocketsphinx_json_labels(path: Path | str) -> list[Label]:
    """Reads the phone-level entries of a pocketsphinx JSON alignment, labels verbatim.

    Args:
        path: The ``.json`` file, written with ``-phone_align yes``.

    Returns:
        Every phone of every word of every utterance, in file order (``SIL`` included).

    Raises:
        LabelError: The file is malformed or a word has no phone level.
    """
    labels = []
    for utterance in read_pocketsphinx_utterances(path):
        for word in utterance.w or []:
            if word.w is None:
                raise LabelError(
                    f"{path}: word {word.t!r} at {word.b:.3f} s has no phones; this is a word "
                    "alignment (write it with `pocketsphinx -phone_align yes align ...`)"
                )
            labels += [Label(phone.t, phone.b, phone.b + phone.d) for phone in word.w]
    return labels


def read_pocketsphinx_json(path: Path | str) -> PhoneTimeline:
    """Reads a pocketsphinx phone alignment (``.phone.json``) as a timeline.

    Args:
        path: The ``.json`` file, written with ``-phone_align yes``.

    Returns:
        The timeline; ``SIL`` and fillers are pauses, gaps between utterances too.

    Raises:
        LabelError: The file is malformed, has no phone level, or phones overlap.
        UnknownPhoneError: A phone is not in the phone set.
    """
    return PhoneTimeline.from_labels(read_pocketsphinx_json_labels(path), where=str(path))
