"""Open a Zenoh session for a role (service, router, tool) from the cell config."""

from __future__ import annotations

import json
from typing import Literal

import zenoh

from schemas.errors import ConfigError
from services.common.config import CellConfig

Role = Literal["service", "router", "tool"]


def zenoh_config(cell: CellConfig, role: Role) -> zenoh.Config:
    file = {"service": cell.zenoh.service_file, "router": cell.zenoh.router_file,
            "tool": cell.zenoh.tool_file}[role]
    path = cell.resolve(file)
    try:
        conf = zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises its own error type for parse errors
        raise ConfigError(f"zenoh config {path}: {exc}") from None
    endpoint = json.dumps([cell.zenoh.endpoint])
    conf.insert_json5("listen/endpoints" if role == "router" else "connect/endpoints", endpoint)
    return conf


def in_process_config() -> zenoh.Config:
    """A peer that neither listens nor scouts: the bus of an in-process integration test."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def open_session(cell: CellConfig, role: Role) -> zenoh.Session:
    return zenoh.open(zenoh_config(cell, role))
