"""Praat TextGrid files: read a phone tier, write a timeline.

Reading accepts Praat's text formats, long (``ooTextFile`` with ``xmin = ...`` keys) and
short (values only), in UTF-8 (with or without a byte-order mark) or UTF-16 (with a
byte-order mark, as Praat writes non-ASCII text). Both are read the way Praat itself
reads them: as a stream of numbers, strings (``""`` escapes a quote) and ``<exists>``
flags, ignoring keys and comments. The binary format is refused.

The phone tier is the interval tier named ``tier`` when given, otherwise the tier named
``phones`` (any case; ``phone`` too), otherwise the first interval tier. Empty intervals
(Praat's unlabelled stretches) are pauses.

Manual correction is: :func:`write_textgrid`, edit the boundaries or labels in Praat,
:func:`read_textgrid`.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from physeme.align.errors import LabelError
from physeme.align.phones import Label, PhoneTimeline

_TOKEN = re.compile(
    r'"(?P<string>(?:[^"]|"")*)"'  # a string; "" is an escaped quote
    r"|\[\s*\d+\s*\]"  # an index such as item [1] or intervals [3]: skipped
    r"|<(?P<flag>exists|absent)>"
    r"|[A-Za-z_][A-Za-z0-9_]*"  # a key such as xmin, size, class: skipped
    r"|(?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
    r"|(?P<comment>!.*)"  # Praat's comment to the end of the line
    r"|\S",  # =, :, anything else: skipped
)
_INTERVAL_TIER = "IntervalTier"
_POINT_TIER = "TextTier"
_PHONE_TIER_NAMES = ("phones", "phone")


@dataclass(frozen=True)
class _Tier:
    cls: str
    name: str
    labels: list[Label]


class _Tokens:
    """The values of a Praat text file in order, with typed accessors."""

    def __init__(self, text: str, where: str) -> None:
        self._where = where
        self._values: Iterator[tuple[str, str]] = self._scan(text)

    @staticmethod
    def _scan(text: str) -> Iterator[tuple[str, str]]:
        for match in _TOKEN.finditer(text):
            for kind in ("string", "flag", "number"):
                value = match.group(kind)
                if value is not None:
                    yield kind, value.replace('""', '"') if kind == "string" else value
                    break

    def _next(self, kind: str, what: str) -> str:
        try:
            found, value = next(self._values)
        except StopIteration:
            raise LabelError(f"{self._where}: file ends where {what} was expected") from None
        if found != kind:
            raise LabelError(f"{self._where}: expected {what} ({kind}), found {value!r}")
        return value

    def string(self, what: str) -> str:
        return self._next("string", what)

    def number(self, what: str) -> float:
        return float(self._next("number", what))

    def count(self, what: str) -> int:
        value = self.number(what)
        if value < 0 or value != int(value):
            raise LabelError(f"{self._where}: {what} must be a count, found {value}")
        return int(value)

    def flag(self, what: str) -> str:
        return self._next("flag", what)


def _decode(data: bytes, where: str) -> str:
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        return data.decode("utf-16")
    if data.startswith(b"ooBinaryFile"):
        raise LabelError(f"{where}: binary TextGrid files are not supported; save as text")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise LabelError(
            f"{where}: neither UTF-16 with a byte-order mark nor UTF-8 ({err})"
        ) from None


def _parse(text: str, where: str) -> list[_Tier]:
    tokens = _Tokens(text, where)
    try:
        file_type = tokens.string("the file type")
    except LabelError:
        file_type = ""
    if file_type != "ooTextFile":
        raise LabelError(
            f'{where}: not a Praat text file (it must start: File type = "ooTextFile")'
        )
    if tokens.string("the object class") != "TextGrid":
        raise LabelError(f"{where}: the Praat object is not a TextGrid")
    tokens.number("xmin")
    tokens.number("xmax")
    if tokens.flag("<exists>") != "exists":
        return []
    tiers = []
    for index in range(tokens.count("the number of tiers")):
        cls = tokens.string(f"tier {index + 1}'s class")
        name = tokens.string(f"tier {index + 1}'s name")
        tokens.number(f"tier {index + 1}'s xmin")
        tokens.number(f"tier {index + 1}'s xmax")
        size = tokens.count(f"tier {index + 1}'s size")
        labels = []
        if cls == _INTERVAL_TIER:
            for item in range(size):
                what = f"tier {name!r} interval {item + 1}"
                start = tokens.number(f"{what} xmin")
                end = tokens.number(f"{what} xmax")
                labels.append(Label(tokens.string(f"{what} text"), start, end))
        elif cls == _POINT_TIER:
            for item in range(size):
                time = tokens.number(f"tier {name!r} point {item + 1} time")
                labels.append(
                    Label(tokens.string(f"tier {name!r} point {item + 1} mark"), time, time)
                )
        else:
            raise LabelError(f"{where}: tier {name!r} has unknown class {cls!r}")
        tiers.append(_Tier(cls, name, labels))
    return tiers


def read_textgrid_labels(path: Path | str, tier: str | None = None) -> list[Label]:
    """Reads the labelled intervals of one interval tier of a TextGrid, labels verbatim.

    Args:
        path: The TextGrid file.
        tier: Name of the tier; ``None`` picks the phone tier as the module docs say.

    Returns:
        The tier's intervals in file order, empty labels included.

    Raises:
        LabelError: The file is not a readable TextGrid, or has no such interval tier.
    """
    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise LabelError(f"cannot read TextGrid {where}: {err.strerror or err}") from None
    tiers = [t for t in _parse(_decode(data, where), where) if t.cls == _INTERVAL_TIER]
    names = ", ".join(repr(t.name) for t in tiers) or "none"
    if tier is not None:
        chosen = [t for t in tiers if t.name == tier]
        if not chosen:
            raise LabelError(f"{where}: no interval tier named {tier!r} (interval tiers: {names})")
    else:
        chosen = [t for t in tiers if t.name.strip().lower() in _PHONE_TIER_NAMES] or tiers
        if not chosen:
            raise LabelError(f"{where}: the TextGrid has no interval tier")
    return chosen[0].labels


def read_textgrid(path: Path | str, tier: str | None = None) -> PhoneTimeline:
    """Reads the phone tier of a Praat TextGrid as a timeline.

    Args:
        path: The TextGrid file (long or short text format, UTF-8 or UTF-16).
        tier: Name of the phone tier; ``None`` picks ``phones`` or the first interval tier.

    Returns:
        The timeline; labels are mapped with :func:`~physeme.align.phones.to_phone`,
        empty intervals are pauses.

    Raises:
        LabelError: The file is malformed, has no such tier, or the tier's intervals overlap.
        UnknownPhoneError: A label is not a phone.
    """
    return PhoneTimeline.from_labels(read_textgrid_labels(path, tier), where=str(path))


def _quote(text: str) -> str:
    return '"' + text.replace('"', '""') + '"'


def format_textgrid(timeline: PhoneTimeline, tier: str = "phones") -> str:
    """The long-format TextGrid text of a timeline (one interval tier, pauses as ``pau``).

    Times are written with ``repr`` precision, so reading the text back gives the same
    timeline exactly.

    Args:
        timeline: The phones to write.
        tier: The tier's name.

    Returns:
        The file's text.
    """
    xmin, xmax = repr(timeline.start_s), repr(timeline.end_s)
    lines = [
        'File type = "ooTextFile"',
        'Object class = "TextGrid"',
        "",
        f"xmin = {xmin}",
        f"xmax = {xmax}",
        "tiers? <exists>",
        "size = 1",
        "item []:",
        "    item [1]:",
        f'        class = "{_INTERVAL_TIER}"',
        f"        name = {_quote(tier)}",
        f"        xmin = {xmin}",
        f"        xmax = {xmax}",
        f"        intervals: size = {len(timeline)}",
    ]
    for index, interval in enumerate(timeline.intervals, start=1):
        lines += [
            f"        intervals [{index}]:",
            f"            xmin = {interval.start_s!r}",
            f"            xmax = {interval.end_s!r}",
            f"            text = {_quote(interval.phone.value)}",
        ]
    return "\n".join(lines) + "\n"


def write_textgrid(path: Path | str, timeline: PhoneTimeline, tier: str = "phones") -> None:
    """Writes a timeline as a long-format, UTF-8 Praat TextGrid with one interval tier.

    Args:
        path: The file to write (replaced if it exists).
        timeline: The phones to write.
        tier: The tier's name.

    Raises:
        LabelError: The file cannot be written.
    """
    path = Path(path)
    try:
        path.write_text(format_textgrid(timeline, tier), encoding="utf-8")
    except OSError as err:
        raise LabelError(f"cannot write TextGrid {path}: {err.strerror or err}") from None
