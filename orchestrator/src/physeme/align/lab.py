"""Festival and HTK label files (``.lab``).

Three layouts are read; which one a file uses is decided from its header and first row,
and every row must then follow it:

* **Festival** (xwaves style): an optional header ending with a line ``#``, then one row
  per segment, ``END COLOUR LABEL``, e.g. ``0.235689 125 pau``: the segment's *end* time
  in seconds, a display colour (ignored) and the label (anything after ``;`` in the label
  column is ignored). The first segment starts at 0, each later one where the previous
  ended; a zero-length segment is skipped. Recognized by the ``#`` header line, or,
  without a header, by an integer second column after a decimal first column.
  Two-column rows ``END LABEL`` are read the same way.
* **HTK**: ``START END LABEL [SCORE ...]`` with integer times in units of 100 ns (a
  second is 10,000,000); only the first transcription (up to a ``///`` line) is read.
  Recognized by two integer time columns.
* **seconds**: ``START END LABEL`` with decimal times in seconds (wavesurfer, Audacity
  label tracks, pocketsphinx's voice-activity ``.lab`` files). A row whose start equals
  its end is a *point* label: it marks where its label's region begins, and the region
  lasts until the next row's start; a final point row has no region unless ``end_s`` is
  given (a point row then lasts until ``end_s``).

Blank lines are ignored.
"""

from __future__ import annotations

import re
from pathlib import Path

from physeme.align.errors import LabelError
from physeme.align.phones import BOUNDARY_TOLERANCE_S, Label, PhoneTimeline

HTK_UNITS_PER_S = 10_000_000
"""HTK label times are in units of 100 ns."""

_INTEGER = re.compile(r"[-+]?\d+")
_DECIMAL = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _is_number(token: str) -> bool:
    return _DECIMAL.fullmatch(token) is not None


def _festival(rows: list[tuple[int, list[str]]], where: str) -> list[Label]:
    labels = []
    start = 0.0
    for number, tokens in rows:
        if len(tokens) < 2 or not _is_number(tokens[0]):
            raise LabelError(f"{where}:{number}: expected 'END [COLOUR] LABEL', found {tokens}")
        end = float(tokens[0])
        label_tokens = tokens[2:] if len(tokens) >= 3 and _is_number(tokens[1]) else tokens[1:]
        text = " ".join(label_tokens).split(";", 1)[0].strip()
        if abs(end - start) <= BOUNDARY_TOLERANCE_S:
            continue  # a zero-length segment (e.g. a first row at 0.0) covers no time
        labels.append(Label(text, start, end))
        start = end
    return labels


def _start_end(
    rows: list[tuple[int, list[str]]], where: str, scale: float, integer: bool
) -> list[Label]:
    labels = []
    for number, tokens in rows:
        pattern = _INTEGER if integer else _DECIMAL
        if len(tokens) < 3 or not all(pattern.fullmatch(t) for t in tokens[:2]):
            kind = "integer 100-ns" if integer else "seconds"
            raise LabelError(
                f"{where}:{number}: expected 'START END LABEL' with {kind} times, found {tokens}"
            )
        labels.append(Label(tokens[2], float(tokens[0]) / scale, float(tokens[1]) / scale))
    return labels


def _resolve_points(labels: list[Label], end_s: float | None) -> list[Label]:
    """Turns point labels (start == end) into regions that last until the next label."""
    out = []
    for index, label in enumerate(labels):
        if label.end_s - label.start_s > BOUNDARY_TOLERANCE_S:
            out.append(label)
            continue
        if index + 1 < len(labels):
            until = labels[index + 1].start_s
        elif end_s is not None:
            until = end_s
        else:
            continue
        out.append(Label(label.text, label.start_s, until))
    return out


def read_lab_labels(path: Path | str, end_s: float | None = None) -> list[Label]:
    """Reads the labelled intervals of a Festival, HTK or seconds ``.lab`` file, verbatim.

    Args:
        path: The label file (UTF-8).
        end_s: End of the recording, seconds: where a final point label's region ends
            (seconds layout only; see the module docs).

    Returns:
        The intervals in file order, times in seconds.

    Raises:
        LabelError: The file cannot be read or a row does not follow the file's layout.
    """
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise LabelError(f"cannot read label file {where}: {err}") from None
    lines = text.splitlines()
    header_end = next((i for i, line in enumerate(lines) if line.strip() == "#"), None)
    first_row = 0 if header_end is None else header_end + 1
    rows = []
    for number, line in enumerate(lines[first_row:], start=first_row + 1):
        if line.strip() == "///":
            break
        tokens = line.split()
        if tokens:
            rows.append((number, tokens))
    if not rows:
        raise LabelError(f"{where}: no label rows")
    first = rows[0][1]
    if header_end is not None:
        return _festival(rows, where)
    if len(first) >= 3 and all(_INTEGER.fullmatch(t) for t in first[:2]):
        return _start_end(rows, where, HTK_UNITS_PER_S, integer=True)
    if len(first) >= 3 and _is_number(first[0]) and _is_number(first[1]):
        if _INTEGER.fullmatch(first[1]) and not _INTEGER.fullmatch(first[0]):
            return _festival(rows, where)
        return _resolve_points(_start_end(rows, where, 1.0, integer=False), end_s)
    if len(first) >= 2 and _is_number(first[0]):
        return _festival(rows, where)
    raise LabelError(f"{where}:{rows[0][0]}: not a Festival, HTK or seconds label row: {first}")


def read_lab(path: Path | str, end_s: float | None = None) -> PhoneTimeline:
    """Reads a Festival, HTK or seconds ``.lab`` file as a phone timeline.

    Args:
        path: The label file.
        end_s: End of the recording, seconds (only for point labels, see the module docs).

    Returns:
        The timeline; labels are mapped with :func:`~physeme.align.phones.to_phone`.

    Raises:
        LabelError: The file is malformed or its intervals overlap.
        UnknownPhoneError: A label is not a phone.
    """
    return PhoneTimeline.from_labels(read_lab_labels(path, end_s), where=str(path))
