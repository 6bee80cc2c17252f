"""MP4 writing with PyAV: the LeRobot exports' videos and the evaluation's rollout videos."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from .errors import DataError


def pick_codec() -> str:
    import av

    for name in ("libx264", "h264", "mpeg4"):
        if name in av.codecs_available:
            try:
                av.codec.Codec(name, "w")
                return name
            except Exception:  # noqa: BLE001 - a decoder-only build names the codec too
                continue
    raise DataError("PyAV has no usable H.264 or MPEG-4 encoder")


class VideoWriter:
    """Frames (H, W, 3) uint8 RGB to one MP4 stream. ``keyframe_every``: a keyframe each so many frames
    (2 for the datasets, which a trainer reads at random frames). ``preview``: for eyes, not training
    (x264's ultrafast at CRF 23: a 240 s rollout film took 1.5 s of CPU against 3.7-4.5 s, at 1.8x the size)."""

    def __init__(self, path: Path, fps: float, width: int, height: int, codec: str | None = None,
                 keyframe_every: int = 2, preview: bool = False):
        import av

        codec = codec or pick_codec()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._c = av.open(str(path), "w")
        self._s = self._c.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        self._s.width, self._s.height, self._s.pix_fmt = width, height, "yuv420p"
        if codec == "libx264":
            crf, preset = ("23", "ultrafast") if preview else ("18", "veryfast")
            self._s.options = {"crf": crf, "preset": preset, "g": str(keyframe_every)}
        else:
            self._s.bit_rate, self._s.options = 4_000_000, {"g": str(keyframe_every)}

    def add(self, rgb: np.ndarray) -> None:
        import av

        for packet in self._s.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
            self._c.mux(packet)

    def close(self) -> None:
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()
