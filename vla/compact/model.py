"""The compact vision-language-action model (the recipe in docs/architecture.md, "Policies").

Per view (each camera, and optional full-resolution crops of one) a 4-layer CNN over RGB + two
coordinate channels; its features are spatial-softmax keypoints (where things are) beside global
average- and max-pooled maps (what is there, and its orientation: keypoints alone lose the target's
yaw). The instruction is a bag of hashed words. With
the proprioception they feed an MLP that outputs an action chunk (steps x [dx dy dz drx dry drz
gripper], normalised) and one stop logit per step: the stop token lives in the gripper dimension of
the decoded action (gripper = 255 where the stop probability passes one half), as in the paper.

With ``part_head`` the trunk also predicts where the part is relative to the TCP: a training-time
auxiliary target from the simulation's ground truth (the loss makes the features locate the part in the
images; ``forward`` and the exported network never compute it, and nothing feeds it back as an input).
"""

from __future__ import annotations

import torch
from torch import nn

from services.common.config import Frozen

from .features import STATE_DIM


class CropConfig(Frozen):
    """A full-resolution window of one camera's image, seen as one more view: the centre and side of the
    square window as fractions of the image (so it does not depend on the camera's resolution)."""

    camera: str = "wrist"
    center_x: float = 0.5
    center_y: float = 0.64
    size: float = 0.42


class ModelConfig(Frozen):
    image_size: int = 64
    cameras: tuple[str, ...] = ("wrist", "side")
    # Extra views cut from the cameras' full-resolution images, each resized to image_size too: the
    # component near the pre-grasp pose, where a whole-image view at 96x96 spends ~1.5 px on 2 mm.
    crops: tuple[CropConfig, ...] = ()
    channels: tuple[int, int, int, int] = (16, 32, 32, 32)
    text_buckets: int = 256
    text_dim: int = 32
    hidden: int = 256
    chunk_steps: int = 4
    action_dim: int = 7
    part_head: bool = False


# The part head's output unit (m): offsets of a few decimetres come out near 1.
PART_SCALE_M = 0.1


def _coords(size: int) -> torch.Tensor:
    lin = torch.linspace(-1.0, 1.0, size)
    yy, xx = torch.meshgrid(lin, lin, indexing="ij")
    return torch.stack([xx, yy])[None]  # (1, 2, H, W)


class CameraEncoder(nn.Module):
    def __init__(self, size: int, channels: tuple[int, ...]):
        super().__init__()
        c1, c2, c3, c4 = channels
        self.convs = nn.Sequential(
            nn.Conv2d(5, c1, 5, stride=2, padding=2), nn.GroupNorm(8, c1), nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 3, padding=1), nn.GroupNorm(8, c2), nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 3, stride=2, padding=1), nn.GroupNorm(8, c3), nn.ReLU(inplace=True),
            nn.Conv2d(c3, c4, 3, padding=1),
        )
        self.register_buffer("coords", _coords(size), persistent=False)
        out = size // 4
        lin = torch.linspace(-1.0, 1.0, out)
        yy, xx = torch.meshgrid(lin, lin, indexing="ij")
        self.register_buffer("grid", torch.stack([xx.reshape(-1), yy.reshape(-1)], dim=1), persistent=False)
        self.features = 4 * c4

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) float in [0, 1] -> (B, features)."""
        b = images.shape[0]
        x = torch.cat([images * 2.0 - 1.0, self.coords.expand(b, -1, -1, -1)], dim=1)
        maps = self.convs(x)  # (B, C, h, w)
        flat = maps.flatten(2)  # (B, C, h*w)
        keypoints = torch.softmax(flat, dim=-1) @ self.grid  # (B, C, 2)
        return torch.cat([keypoints.flatten(1), flat.mean(-1), flat.amax(-1)], dim=1)


class CompactVLA(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        views = len(config.cameras) + len(config.crops)
        self.encoders = nn.ModuleList(CameraEncoder(config.image_size, config.channels) for _ in range(views))
        self.text = nn.EmbeddingBag(config.text_buckets, config.text_dim, mode="mean", padding_idx=0)
        width = sum(e.features for e in self.encoders) + config.text_dim + STATE_DIM
        self.trunk = nn.Sequential(
            nn.Linear(width, config.hidden), nn.LayerNorm(config.hidden), nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.hidden), nn.ReLU(inplace=True),
        )
        self.actions = nn.Linear(config.hidden, config.chunk_steps * config.action_dim)
        self.stop = nn.Linear(config.hidden, config.chunk_steps)
        self.part = nn.Linear(config.hidden, 3) if config.part_head else None

    def hidden(self, images: torch.Tensor, state: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """images (B, views, 3, H, W) float [0, 1] (the cameras, then the crops); state (B, STATE_DIM)
        normalised; text (B, L) ids. Returns the trunk's output (B, hidden)."""
        feats = [enc(images[:, i]) for i, enc in enumerate(self.encoders)]
        return self.trunk(torch.cat(feats + [self.text(text), state], dim=1))

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised actions (B, steps, action_dim) and stop logits (B, steps)."""
        c = self.config
        return self.actions(h).view(-1, c.chunk_steps, c.action_dim), self.stop(h)

    def forward(self, images: torch.Tensor, state: torch.Tensor,
                text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.hidden(images, state, text))


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
