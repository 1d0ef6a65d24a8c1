"""Read a phone timeline from any supported label file, chosen by its name."""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from physeme.align.errors import LabelError
from physeme.align.lab import read_lab
from physeme.align.phones import PhoneTimeline
from physeme.align.pocketsphinx_json import read_pocketsphinx_json
from physeme.align.textgrid import read_textgrid

LABEL_SUFFIXES = (".TextGrid", ".lab", ".json")
"""Suffixes :func:`read_timeline` knows (case-insensitive)."""


def read_timeline_json(path: Path | str) -> PhoneTimeline:
    """Reads a timeline written as Physeme JSON (``timeline.model_dump_json()``).

    Args:
        path: The ``.json`` file: a list of ``{"phone", "start_s", "end_s"}``.

    Returns:
        The validated timeline.

    Raises:
        LabelError: The file cannot be read or is not a valid timeline.
    """
    path = Path(path)
    try:
        return PhoneTimeline.model_validate_json(path.read_bytes())
    except OSError as err:
        raise LabelError(f"cannot read {path}: {err.strerror or err}") from None
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        raise LabelError(f"{path}: not a phone timeline: {where}: {first['msg']}") from None


def write_timeline_json(path: Path | str, timeline: PhoneTimeline) -> None:
    """Writes a timeline as Physeme JSON (a list of ``{"phone", "start_s", "end_s"}``).

    Args:
        path: The file to write (replaced if it exists).
        timeline: The phones to write.

    Raises:
        LabelError: The file cannot be written.
    """
    path = Path(path)
    try:
        path.write_text(timeline.model_dump_json(indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise LabelError(f"cannot write {path}: {err.strerror or err}") from None


def read_timeline(path: Path | str) -> PhoneTimeline:
    """Reads phone labels from a TextGrid, a ``.lab`` file or a JSON file.

    ``.TextGrid``: :func:`~physeme.align.textgrid.read_textgrid` (the phone tier);
    ``.lab``: :func:`~physeme.align.lab.read_lab`; ``.json``: a pocketsphinx phone
    alignment (an object with ``"w"``, see :mod:`physeme.align.pocketsphinx_json`) or
    Physeme's own timeline JSON (a list).

    Args:
        path: The label file.

    Returns:
        The timeline.

    Raises:
        LabelError: The suffix is unknown, or the file is malformed.
        UnknownPhoneError: A label is not a phone.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".textgrid":
        return read_textgrid(path)
    if suffix == ".lab":
        return read_lab(path)
    if suffix == ".json":
        try:
            head = path.read_bytes().lstrip()[:1]
        except OSError as err:
            raise LabelError(f"cannot read {path}: {err.strerror or err}") from None
        return read_timeline_json(path) if head == b"[" else read_pocketsphinx_json(path)
    raise LabelError(
        f"{path}: unknown label file type {path.suffix!r} (known: {', '.join(LABEL_SUFFIXES)})"
    )
