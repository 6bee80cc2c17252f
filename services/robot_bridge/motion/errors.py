"""Exceptions of the motion executor, rooted at the project's exception root."""

from schemas.errors import SelfVlaError


class MotionError(SelfVlaError, ValueError):
    """Root of every motion-executor error: a command or configuration the executor refuses."""


class InvalidLimits(MotionError):
    """A :class:`MotionLimits` that cannot be used (non-positive or non-finite bound)."""


class InvalidPath(MotionError):
    """A path command that cannot be executed (NaN, negative speed, bad blend, bad gripper value)."""


class InvalidChunk(MotionError):
    """A servo chunk that cannot be executed (bad shape, NaN, step dt out of bounds, step too large)."""


class PlanningFailed(MotionError):
    """Ruckig refused a segment the executor believed feasible (a bug or degenerate numbers)."""
