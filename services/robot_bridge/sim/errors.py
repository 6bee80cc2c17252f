"""Exceptions raised by the simulated cell, rooted at the project's exception root."""

from schemas.errors import SelfVlaError


class SimError(SelfVlaError, ValueError):
    """A request the simulated cell cannot honour (unknown task or camera, bad argument)."""


class SceneError(SimError):
    """The scene could not be composed or does not contain an element the cell relies on."""
