"""`MapEstimator`: the maps a photo implies, read from the photo directly (no latent in between).

A small U-Net (as DeepBump and the image-to-material tools of Substance Sampler and RTX Remix
estimate maps from a photo): the photo, normalised per image and channel so that exposure and
white balance do not change the answer, goes through four levels of 3x3 convolutions and back up
with skip connections. Out come, per pixel, the tangent-space normal's x and y (z follows, facing
out), roughness, metalness and a relative height.

    estimator = MapEstimator(EstimatorConfig())
    out = estimator(photo)   # (B, 3, H, W) sRGB in [0, 1] -> {"normal": (B, 3, H, W), "roughness": ...}
    maps = estimate(estimator, photo_hwc, tileable=True)   # any size, in overlapping tiles: numpy maps
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

CONFIG_NAME, WEIGHTS_NAME = "estimator.json", "estimator.safetensors"
SHIPPED = Path(__file__).resolve().parents[1] / "weights" / "estimator"  # the package's own, where it ships one


@dataclass(frozen=True)
class EstimatorConfig:
    widths: tuple[int, ...] = (16, 32, 64, 96)  # channels at each level; each level halves the size

    @property
    def multiple(self) -> int:
        """Input sides must be multiples of this."""
        return 2 ** (len(self.widths) - 1)


def _block(c_in: int, c_out: int) -> nn.Sequential:
    # BatchNorm, not GroupNorm: at inference it is a fixed affine map, so a pixel's maps do not
    # depend on the tile or window it was estimated in (tiles agree, a tileable photo's maps wrap)
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.SiLU(),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.SiLU())


class MapEstimator(nn.Module):
    def __init__(self, config: EstimatorConfig = EstimatorConfig()):
        super().__init__()
        self.config = config
        w = config.widths
        self.down = nn.ModuleList([_block(6, w[0])] + [_block(a, b) for a, b in zip(w, w[1:])])
        self.up = nn.ModuleList([_block(b + a, a) for a, b in zip(w[:-1], w[1:])])
        self.head = nn.Conv2d(w[0], 5, 1)  # normal x, y; roughness; metalness; height

    @staticmethod
    def statistics(photo: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, 1, 1) mean and spread of each channel: what `normalise` divides out."""
        return photo.mean(dim=(2, 3), keepdim=True), photo.std(dim=(2, 3), keepdim=True).clamp_min(0.02)

    @classmethod
    def normalise(cls, photo: torch.Tensor, statistics=None) -> torch.Tensor:
        """(B, 3, H, W) sRGB -> (B, 6, H, W): each channel over its mean and spread (the colour's
        exposure and balance divided out; a tile uses its whole photo's), and the photo itself
        around mid grey (its absolute tone)."""
        mean, std = statistics if statistics is not None else cls.statistics(photo)
        return torch.cat([(photo - mean) / std, (photo - 0.5) * 2], dim=1)

    def forward(self, photo: torch.Tensor, statistics=None) -> dict[str, torch.Tensor]:
        x = self.normalise(photo, statistics)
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
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / CONFIG_NAME).write_text(json.dumps(asdict(self.config), indent=1) + "\n")
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(folder / WEIGHTS_NAME))
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> "MapEstimator":
        folder = Path(folder)
        raw = json.loads((folder / CONFIG_NAME).read_text())
        model = cls(EstimatorConfig(widths=tuple(raw["widths"])))
        model.load_state_dict(load_file(str(folder / WEIGHTS_NAME)))
        return model.eval()


def shipped_estimator() -> MapEstimator | None:
    """The estimator the package ships, or None where it ships none."""
    return MapEstimator.load(SHIPPED) if (SHIPPED / WEIGHTS_NAME).is_file() else None


TILE, OVERLAP = 1152, 64  # pixels: photos over 1K are estimated in tiles this size, blended over the overlap


@torch.no_grad()
def estimate(model: MapEstimator, photo: np.ndarray, tileable: bool, tile: int = TILE,
             overlap: int = OVERLAP) -> dict[str, np.ndarray]:
    """(H, W, 3) sRGB photo -> {"normal": (H, W, 3) unit vectors, "roughness", "metalness", "height":
    (H, W, 1)}. The photo is padded (wrapping when it tiles, mirrored when not) to whole tiles of at
    most `tile` pixels that overlap by `overlap`, each blended in with a ramp over its overlap, so
    memory follows the tile and a tileable photo's maps tile too."""
    h, w = photo.shape[:2]
    pad = overlap // 2
    (height, size_y, rows), (width, size_x, columns) = (_grid(n + 2 * pad, tile, overlap, model) for n in (h, w))
    mode = "wrap" if tileable else "symmetric"
    padded = np.pad(photo[..., :3], ((pad, height - h - pad), (pad, width - w - pad), (0, 0)), mode=mode)
    statistics = MapEstimator.statistics(torch.from_numpy(np.ascontiguousarray(photo[..., :3])).permute(2, 0, 1)[None])
    sums, weights = {}, np.zeros((height, width, 1), np.float32)
    ramp = lambda n: np.clip(np.minimum(np.arange(n) + 0.5, n - np.arange(n) - 0.5) / max(overlap / 2, 1), 0, 1)  # noqa: E731
    blend = (ramp(size_y)[:, None] * ramp(size_x)[None, :])[..., None].astype(np.float32) + 1e-4
    for y in rows:
        for x in columns:
            window = torch.from_numpy(np.ascontiguousarray(padded[y:y + size_y, x:x + size_x])).permute(2, 0, 1)[None]
            out = model(window.float(), statistics)
            for name, value in out.items():
                arr = value[0].permute(1, 2, 0).numpy()
                sums.setdefault(name, np.zeros((height, width, arr.shape[2]), np.float32))
                sums[name][y:y + size_y, x:x + size_x] += arr * blend
            weights[y:y + size_y, x:x + size_x] += blend
    maps = {name: (total / weights)[pad:pad + h, pad:pad + w] for name, total in sums.items()}
    maps["normal"] /= np.maximum(np.linalg.norm(maps["normal"], axis=2, keepdims=True), 1e-6)
    return maps


def _grid(n: int, tile: int, overlap: int, model: MapEstimator) -> tuple[int, int, range]:
    """(padded length, window length, window starts) covering `n` pixels: one window when it fits
    a tile (rounded up to a size the model's levels divide), else tiles overlapping by `overlap`."""
    if n <= tile:
        m = model.config.multiple
        return -(-n // m) * m, -(-n // m) * m, range(0, 1)
    step = tile - overlap
    count = -(-(n - overlap) // step)
    return count * step + overlap, tile, range(0, count * step, step)
