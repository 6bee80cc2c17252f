"""What the compact VLA sees, computed the same way in training and at run time: camera images
resized to the model's input, proprioception as a continuous vector, the instruction as token ids.
Nothing here reads privileged simulation state."""

from __future__ import annotations

import re
import zlib

import cv2
import numpy as np

from geometry import pose as P

STATE_DIM = 10  # TCP position (3), first two columns of its rotation matrix (6), gripper width (1)


def resize_image(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3) uint8, area-averaged (what a camera at that resolution sees)."""
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return rgb
    return cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)


def decode_image(jpeg: bytes, size: int) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("camera image is not a decodable JPEG")
    return resize_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size)


def state_features(tcp_pose: np.ndarray, gripper_width: np.ndarray) -> np.ndarray:
    """(N, 6) UR poses + (N,) widths -> (N, STATE_DIM) float32. The rotation enters as matrix columns:
    the UR axis-angle of a tool-down pose sits near |r| = pi, where it flips sign."""
    tcp = np.atleast_2d(np.asarray(tcp_pose, dtype=float))
    width = np.atleast_1d(np.asarray(gripper_width, dtype=float))
    rot = np.stack([P.rotvec_to_matrix(r)[:, :2].T.reshape(-1) for r in tcp[:, 3:]])
    return np.column_stack([tcp[:, :3], rot, width]).astype(np.float32)


def tokens(instruction: str, buckets: int) -> list[int]:
    """Hashed words (ids 1..buckets-1; 0 pads). Deterministic, no vocabulary file to ship."""
    words = re.findall(r"[a-z0-9]+", instruction.lower()) or ["<empty>"]
    return [1 + zlib.crc32(w.encode()) % (buckets - 1) for w in words]


def token_batch(instructions: list[str], buckets: int) -> np.ndarray:
    ids = [tokens(s, buckets) for s in instructions]
    out = np.zeros((len(ids), max(len(i) for i in ids)), dtype=np.int64)
    for row, i in zip(out, ids):
        row[: len(i)] = i
    return out
