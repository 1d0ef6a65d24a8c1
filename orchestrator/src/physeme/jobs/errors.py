"""Typed errors of the job machinery (states and shard planning)."""

from __future__ import annotations

from physeme.errors import PhysemeError


class JobError(PhysemeError):
    """Base class of every job-machinery error."""


class InvalidTransitionError(JobError):
    """A state change that is not an edge of the state machine (e.g. pending → completed)."""

    def __init__(self, what: str, current: str, new: str, allowed: frozenset[str]) -> None:
        allowed_text = ", ".join(sorted(allowed)) or "none"
        super().__init__(
            f"{what}: cannot go from {current} to {new} (allowed from {current}: {allowed_text})"
        )
        self.what = what
        self.current = current
        self.new = new


class TerminalStateError(InvalidTransitionError):
    """A state change out of a terminal state (completed, failed, cancelled)."""


class ShardPlanError(JobError):
    """The shard planner was given inputs it cannot plan (bad counts, costs or sizes)."""
