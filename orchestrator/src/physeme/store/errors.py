"""Typed errors of the store."""

from __future__ import annotations

from physeme.errors import PhysemeError


class StoreError(PhysemeError):
    """Base class of every store error."""


class NotFoundError(StoreError):
    """A referenced row (job, model, take, shard, token) does not exist."""


class IdempotencyConflictError(StoreError):
    """An idempotency key was reused for a different submission."""


class ShardLeaseError(StoreError):
    """A worker acted on a shard it no longer holds (released, reclaimed or finished)."""


class MigrationError(StoreError):
    """The database schema cannot be brought to the version this code expects."""
