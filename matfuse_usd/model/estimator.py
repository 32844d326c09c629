"""`MapEstimator`: the maps a photo implies, read from the photo directly (no latent in between).

A small U-Net (as DeepBump and the image-to-material tools of Substance Sampler and RTX Remix
estimate maps from a photo): the photo, normalised per image and channel so that exposure and
white balance do not change the answer, goes through four levels of 3x3 convolutions and back up
with skip connections. Out come, per pixel, the tangent-space normal's x and y (z follows, facing
out), roughness, metalness and a relative height.

    estimator = MapEstimator(EstimatorConfig())
    out = estimator(photo)   # (B, 3, H, W) sRGB in [0, 1] -> {"normal": (B, 3, H, W), "roughness": ...}
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

CONFIG_NAME, WEIGHTS_NAME = "estimator.json", "estimator.safetensors"


@dataclass(frozen=True)
class EstimatorConfig:
    widths: tuple[int, ...] = (16, 32, 64, 96)  # channels at each level; each level halves the size
    groups: int = 8  # GroupNorm groups

    @property
    def multiple(self) -> int:
        """Input sides must be multiples of this."""
        return 2 ** (len(self.widths) - 1)


def _block(c_in: int, c_out: int, groups: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.GroupNorm(min(groups, c_out), c_out), nn.SiLU(),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.GroupNorm(min(groups, c_out), c_out), nn.SiLU())


class MapEstimator(nn.Module):
    def __init__(self, config: EstimatorConfig = EstimatorConfig()):
        super().__init__()
        self.config = config
        w, g = config.widths, config.groups
        self.down = nn.ModuleList([_block(6, w[0], g)] + [_block(a, b, g) for a, b in zip(w, w[1:])])
        self.up = nn.ModuleList([_block(b + a, a, g) for a, b in zip(w[:-1], w[1:])])
        self.head = nn.Conv2d(w[0], 5, 1)  # normal x, y; roughness; metalness; height

    @staticmethod
    def normalise(photo: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) sRGB -> (B, 6, H, W): each channel over its own mean and spread (the colour's
        exposure and balance divided out), and the photo itself around mid grey (its absolute tone)."""
        mean = photo.mean(dim=(2, 3), keepdim=True)
        std = photo.std(dim=(2, 3), keepdim=True).clamp_min(0.02)
        return torch.cat([(photo - mean) / std, (photo - 0.5) * 2], dim=1)

    def forward(self, photo: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.normalise(photo)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else F.avg_pool2d(x, 2))
            skips.append(x)
        for block, skip in zip(reversed(self.up), reversed(skips[:-1])):
            x = block(torch.cat([F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False),
                                 skip], dim=1))
        raw = self.head(x)  # (B, 5, H, W)
        xy = torch.tanh(raw[:, 0:2])
        z = (1 - xy.pow(2).sum(dim=1, keepdim=True)).clamp_min(1e-3).sqrt()
        normal = torch.cat([xy, z], dim=1)
        return {"normal": normal / normal.norm(dim=1, keepdim=True),  # unit vectors, +Y up (OpenGL)
                "roughness": torch.sigmoid(raw[:, 2:3]), "metalness": torch.sigmoid(raw[:, 3:4]),
                "height": raw[:, 4:5]}

    # --- files: the config saved beside the weights ------------------------------------------
    def save(self, folder: str | Path) -> Path:
        from safetensors.torch import save_file
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / CONFIG_NAME).write_text(json.dumps(asdict(self.config), indent=1) + "\n")
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(folder / WEIGHTS_NAME))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> "MapEstimator":
        from safetensors.torch import load_file
        folder = Path(folder)
        raw = json.loads((folder / CONFIG_NAME).read_text())
        model = cls(EstimatorConfig(widths=tuple(raw["widths"]), groups=int(raw["groups"])))
        model.load_state_dict(load_file(str(folder / WEIGHTS_NAME)))
        return model.eval()
