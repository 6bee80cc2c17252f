"""What ``selfvla dataset build|export`` call (``selfvla record`` is :mod:`selfvla.record`)."""

from __future__ import annotations

from pathlib import Path


def build(raw: list[str], out: str, hz: list[int] | None = None, kinds: list[str] | None = None) -> dict:
    from .build import KINDS, build_datasets

    built = build_datasets([Path(r) for r in raw], Path(out), tuple(hz or (30, 10)), tuple(kinds or KINDS))
    return {b.name: {"episodes": b.episodes, "frames": b.frames, "path": str(b.path)} for b in built}


def export(data: str, fmt: str, out: str) -> dict:
    if fmt == "rlds":
        from .rlds import export_rlds

        return export_rlds(Path(data), Path(out)) | {"format": fmt, "out": out}
    from .lerobot import export as do_export

    return do_export(Path(data), fmt, Path(out))
