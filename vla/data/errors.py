"""Errors of the data tools."""

from schemas.errors import SelfVlaError


class DataError(SelfVlaError, ValueError):
    """A recording, dataset or export that cannot be used or made."""
