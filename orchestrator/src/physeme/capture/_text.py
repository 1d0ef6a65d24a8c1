"""Formatting of numeric tables for the text marker formats (TRC, CSV)."""

from __future__ import annotations

import re

import numpy as np
from numpy.typing import NDArray


def format_rows(values: NDArray[np.float64], separator: str, decimals: int) -> list[str]:
    """One line per row, cells with ``decimals`` decimals, NaN as an empty cell.

    Args:
        values: rows × cells.
        separator: Between cells.
        decimals: Digits after the point.
    """
    if values.shape[1] == 0:
        return [""] * values.shape[0]
    template = separator.join([f"%.{decimals}f"] * values.shape[1])
    # "%f" writes NaN as "nan", a string no finite number contains.
    return [(template % tuple(row)).replace("nan", "") for row in values.tolist()]


class CellError(ValueError):
    """A cell of a numeric table is not a finite number.

    Attributes:
        row: 0-based index of the row in the lines given.
        column: 0-based index of the cell in its row.
        cell: The cell's text.
        reason: "is not a number" or "is infinite".
    """

    def __init__(self, row: int, column: int, cell: str, reason: str = "is not a number") -> None:
        super().__init__(f"row {row + 1}, column {column + 1}: {cell!r} {reason}")
        self.row = row
        self.column = column
        self.cell = cell
        self.reason = reason


def parse_rows(lines: list[str], separator: str, n_cells: int) -> NDArray[np.float64]:
    """Parses lines of ``n_cells`` finite numbers each; an empty (or blank) cell is NaN.

    The caller checks the cell count of each line first.

    Returns:
        rows × n_cells, float64.

    Raises:
        CellError: The first cell that is not a number (or is infinite).
    """
    if not lines:
        return np.zeros((0, n_cells))
    # Fast path: mark empty cells, then let numpy parse one whitespace-separated stream.
    sep = re.escape(separator)
    empty = re.compile(rf"(?:^|(?<={sep}))(?={sep}|$)", re.MULTILINE)
    text = empty.sub("nan", "\n".join(lines)).replace(separator, " ")
    tokens = text.split()
    table: NDArray[np.float64] | None = None
    if len(tokens) == len(lines) * n_cells:
        try:
            table = np.array(tokens, dtype=np.float64).reshape(len(lines), n_cells)
        except ValueError:
            pass
    if table is None:
        table = np.empty((len(lines), n_cells))
        for i, line in enumerate(lines):
            for j, cell in enumerate(line.split(separator)):
                try:
                    table[i, j] = float(cell) if cell.strip() else np.nan
                except ValueError:
                    raise CellError(i, j, cell) from None
    infinite = np.argwhere(np.isinf(table))
    if len(infinite):
        i, j = (int(k) for k in infinite[0])
        raise CellError(i, j, lines[i].split(separator)[j], "is infinite")
    return table
