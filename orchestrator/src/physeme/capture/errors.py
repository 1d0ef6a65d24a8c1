"""The one error type of capture import."""

from __future__ import annotations

from pathlib import Path

from physeme.errors import PhysemeError


class CaptureError(PhysemeError):
    """A capture file (markers, audio, transcript, labels, name map) cannot be used.

    The message is one line that names the file and says what is wrong with it; the
    CLI prints it as is. Readers raise it instead of returning partial results.
    """

    @classmethod
    def in_file(cls, path: Path | str, problem: str) -> CaptureError:
        """Builds the error for ``path`` with a one-line ``problem`` description."""
        one_line = " ".join(problem.split())
        return cls(f"{path}: {one_line}")
