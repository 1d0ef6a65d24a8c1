"""Typed errors of physeme extraction and physeme-set rebuilds."""

from __future__ import annotations

from physeme.errors import PhysemeError


class PhysemeInputError(PhysemeError):
    """A take's signals or phone labels cannot be cut into physemes (shapes, rates, files).

    The message names the take (or file) and what is wrong with it.
    """


class RebuildError(PhysemeError):
    """A physeme-set rebuild could not run (e.g. no take has phone labels)."""
