"""The compact VLA checkpoints the project ships (made by ``selfvla train``; see README.md here)."""

from __future__ import annotations

from pathlib import Path

from schemas.errors import ConfigError

SHIPPED_DIR = Path(__file__).resolve().parent


def resolve_checkpoint(name_or_path: str) -> Path:
    """A checkpoint file path, or the name of a shipped one (``planner_10hz`` -> vla/checkpoints/planner_10hz.pt)."""
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    shipped = SHIPPED_DIR / f"{name_or_path}.pt"
    if shipped.is_file():
        return shipped
    have = sorted(p.stem for p in SHIPPED_DIR.glob("*.pt"))
    raise ConfigError(f"no checkpoint {name_or_path!r}: not a file, and not one of the shipped {have}")
