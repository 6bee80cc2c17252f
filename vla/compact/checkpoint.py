"""A checkpoint file: weights + everything needed to run them (model config, normalisation, rate,
role) + where they came from (training config, data hash, metrics). One file, loaded with
``torch.load(weights_only=True)``: no pickled code."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from schemas.errors import ConfigError
from schemas.messages import STOP_TOKEN

from .features import state_features, token_batch
from .model import CompactVLA, ModelConfig

FORMAT = "selfvla-compact-vla/1"


@dataclass
class Normalization:
    state_mean: np.ndarray
    state_std: np.ndarray
    action_mean: np.ndarray  # (action_dim,), gripper over non-stop frames
    action_std: np.ndarray

    def to_dict(self) -> dict:
        return {k: np.asarray(v, dtype=float).tolist() for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict) -> Normalization:
        return cls(**{k: np.asarray(d[k], dtype=np.float32)
                      for k in ("state_mean", "state_std", "action_mean", "action_std")})


@dataclass
class Checkpoint:
    model_config: ModelConfig
    norm: Normalization
    state_dict: dict
    role: str
    hz: float
    meta: dict = field(default_factory=dict)  # training config, data hash, metrics, command

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save({"format": FORMAT, "model_config": self.model_config.model_dump(mode="json"),
                    "norm": self.norm.to_dict(), "state_dict": self.state_dict, "role": self.role,
                    "hz": float(self.hz), "meta": self.meta}, tmp)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Checkpoint:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"checkpoint {path} does not exist")
        try:
            raw = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a truncated file, a foreign pickle: all the same to the caller
            raise ConfigError(f"{path} is not a loadable {FORMAT} checkpoint: {str(exc).splitlines()[0]}") from None
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            raise ConfigError(f"{path} is not a {FORMAT} checkpoint")
        return cls(ModelConfig(**raw["model_config"]), Normalization.from_dict(raw["norm"]), raw["state_dict"],
                   raw["role"], raw["hz"], raw.get("meta", {}))


class CompactPolicy:
    """Inference: images + proprioception + instruction -> an action chunk (steps, 7) in robot units,
    the stop token (gripper 255) from the first step whose stop probability passes ``stop_probability``."""

    def __init__(self, checkpoint: Checkpoint, threads: int | None = 1, stop_probability: float = 0.5):
        if threads:
            torch.set_num_threads(threads)
        if not 0.0 < stop_probability < 1.0:
            raise ConfigError(f"stop probability {stop_probability} outside (0, 1)")
        self.stop_probability = stop_probability
        self.checkpoint = checkpoint
        self.config = checkpoint.model_config
        self.model = CompactVLA(self.config)
        self.model.load_state_dict(checkpoint.state_dict)
        self.model.eval()
        n = checkpoint.norm
        self._state_mean, self._state_std = n.state_mean, n.state_std
        self._action_mean, self._action_std = n.action_mean, n.action_std
        self._text = torch.zeros((1, 1), dtype=torch.long)

    @classmethod
    def load(cls, path: str | Path, threads: int | None = 1, stop_probability: float = 0.5) -> CompactPolicy:
        return cls(Checkpoint.load(path), threads, stop_probability)

    def set_instruction(self, instruction: str) -> None:
        self._text = torch.from_numpy(token_batch([instruction], self.config.text_buckets))

    @torch.inference_mode()
    def act(self, images: np.ndarray, tcp_pose: np.ndarray, gripper_width: float) -> np.ndarray:
        """images (cameras, S, S, 3) uint8 in the checkpoint's camera order."""
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)[None].float() / 255.0
        s = (state_features(tcp_pose, gripper_width) - self._state_mean) / self._state_std
        actions, stop = self.model(x, torch.from_numpy(s), self._text)
        chunk = actions[0].numpy() * self._action_std + self._action_mean
        chunk[:, 6] = np.clip(chunk[:, 6], 0.0, 1.0)
        stops = np.flatnonzero(torch.sigmoid(stop[0]).numpy() > self.stop_probability)
        if len(stops):
            chunk = chunk[: stops[0] + 1]
            chunk[-1, :6], chunk[-1, 6] = 0.0, STOP_TOKEN
        return chunk.astype(float)
