"""Structured logging: one JSON object per line on stderr, and a once-per-kind rejection log."""

from __future__ import annotations

import json
import logging
import sys
import time


class JsonFormatter(logging.Formatter):
    def __init__(self, service: str):
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        entry = {"ts": round(time.time(), 6), "service": self.service, "level": record.levelname.lower(),
                 "msg": record.getMessage()}
        fields = getattr(record, "fields", None)
        if fields:
            entry.update(fields)
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


class TextFormatter(logging.Formatter):
    """One line per record for a terminal: the logger (the service), the level, the message and its fields."""

    def format(self, record: logging.LogRecord) -> str:
        fields = getattr(record, "fields", None) or {}
        text = " ".join([f"{record.name} {record.levelname.lower()}: {record.getMessage()}",
                         *(f"{k}={v}" for k, v in fields.items())])
        return text + ("\n" + self.formatException(record.exc_info) if record.exc_info else "")


def terminal_logging(level: int = logging.WARNING) -> None:
    """Services run in this process (an in-process cell) log to stderr one line per record, fields
    included, unless the process has set up its logging already."""
    root = logging.getLogger()
    if root.handlers:
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(TextFormatter())
    root.addHandler(handler)
    root.setLevel(level)


def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return logging.getLogger(service)


def log_event(logger: logging.Logger, level: int, msg: str, **fields) -> None:
    logger.log(level, msg, extra={"fields": fields})
