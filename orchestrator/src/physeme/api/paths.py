"""File paths in requests: they must resolve inside the configured data roots."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from physeme.api.errors import PathOutsideRootsError


def resolve_in_roots(raw: str, roots: Sequence[Path]) -> Path:
    """Resolves a path from a request and checks it lies inside one of ``roots``.

    A relative path is taken relative to the first root. ``..`` is refused outright
    (whether or not it would stay inside), and the check runs on the path with symlinks
    resolved, so a link inside a root that points out of it is refused too.

    Args:
        raw: The path as the client sent it.
        roots: Absolute, resolved folders (:attr:`ApiSettings.data_roots`).

    Returns:
        The resolved absolute path.

    Raises:
        PathOutsideRootsError: The path is malformed, uses ``..``, or resolves outside
            every root (or no roots are configured).
    """
    if not roots:
        raise PathOutsideRootsError(
            f"path {raw!r} refused: the server has no data roots (PHYSEME_API_DATA_ROOTS)"
        )
    if "\x00" in raw:
        raise PathOutsideRootsError("path contains a NUL character")
    path = Path(raw)
    if ".." in path.parts:
        raise PathOutsideRootsError(
            f"path {raw!r} contains '..'; give a path inside the data roots"
        )
    candidate = path if path.is_absolute() else roots[0] / path
    try:
        resolved = candidate.resolve(strict=False)
    except (OSError, RuntimeError, ValueError) as error:
        raise PathOutsideRootsError(f"path {raw!r} cannot be resolved: {error}") from None
    for root in roots:
        if resolved.is_relative_to(root):
            return resolved
    listed = ", ".join(str(r) for r in roots)
    raise PathOutsideRootsError(f"path {raw!r} is outside the data roots ({listed})")
