"""The project's exception root. Every error we raise on purpose derives from :class:`SelfVlaError`."""


class SelfVlaError(Exception):
    """Root of the project's exceptions."""


class DecodeError(SelfVlaError, ValueError):
    """A payload that must not be acted on. ``kind`` is a short stable label for counters and logs."""

    def __init__(self, kind: str, reason: str):
        super().__init__(f"{kind}: {reason}")
        self.kind = kind
        self.reason = reason


class ConfigError(SelfVlaError, ValueError):
    """A configuration file that cannot be used."""
