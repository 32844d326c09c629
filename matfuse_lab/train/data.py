"""Dataset choice for the trainers: procedural seeds or a folder of materials."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from matfuse_usd.errors import UsageError
from matfuse_usd.maps import linear_to_srgb, srgb_to_linear
from matfuse_usd.priors.lexicon import database
from ..data.datasets import FolderDataset, MixedDataset, ProceduralDataset, RealPBRDataset
from .config import parse_fold


def parse_seeds(text: str) -> range:
    """'0:2000' -> range(0, 2000)."""
    start, _, stop = text.partition(":")
    return range(int(start), int(stop))


def build_dataset(cfg, crop: int | None, conditions: bool = True):
    """The run's training items; `conditions` False: a VQ's, which reads the maps alone (see collate_maps)."""
    if cfg.data == "procedural":
        data = ProceduralDataset(parse_seeds(cfg.train_seeds), size=cfg.size, crop=crop, variants=cfg.variants)
    else:
        data = FolderDataset(cfg.data, layout=cfg.layout, crop=crop)
    if not cfg.real:
        return data
    real = real_materials(cfg.real, cfg.hold_out)
    length = max(round(len(data) * cfg.real_share / (1 - cfg.real_share)), len(real))
    real_data = RealPBRDataset(real, length, size=cfg.size, crop=crop, seed=cfg.seed, conditions=conditions,
                               metal_tints=getattr(cfg, "metal_tints", 0.0))  # a VQ's setting
    return MixedDataset(data, real_data, cfg.real_share)


def real_materials(folder: str, holdout: str = ""):
    """The scans of `folder` less the held-out fold of `holdout` ('K/N')."""
    from ..data.real_pbr import family_folds, load_real_pbr
    if not (Path(folder) / "manifest.json").is_file():
        raise UsageError(f"--real {folder}: no manifest.json there (a folder laid out as fixtures/real-pbr)")
    materials = load_real_pbr(folder)
    if holdout:
        k, n = parse_fold(holdout)
        left_out = set(family_folds(materials, n)[k])
        materials = [m for m in materials if m.name not in left_out]
    return materials


def loader_workers() -> int:
    """Processes that make the training items while this one trains: all cores but one, at most 8."""
    return max(0, min(8, len(os.sched_getaffinity(0)) - 1))


def materials(dataset, workers: int, start: int = 0):
    """dataset.load(start), dataset.load(start + 1), ... in order, made by `workers` processes (0: by this one)."""
    indices = range(start, len(dataset))
    if workers == 0:
        yield from (dataset.load(i) for i in indices)
        return
    # batch_size=None hands each index to collate_fn in a worker, so load(i) runs there.
    for item in DataLoader(indices, batch_size=None, num_workers=workers, collate_fn=dataset.load):
        # Copies in this process's memory: a worker's tensor keeps a shared-memory file open while it lives.
        yield {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in item.items()}


def fill_caches(dataset, workers: int) -> None:
    """Generate a procedural dataset's materials once, `workers` processes at a time, before the loader's
    own workers fork (each then starts with them instead of generating its own copy)."""
    parts = [dataset.first, dataset.second] if isinstance(dataset, MixedDataset) else [dataset]
    for part in parts:
        if isinstance(part, ProceduralDataset) and part._cache is not None:
            for i, item in enumerate(materials(part, workers)):
                part._cache[i] = item


def mix_maps(maps: torch.Tensor, probability: float, gen: torch.Generator) -> torch.Tensor:
    """(B, 12, H, W) packed maps -> the same, where each sample drawn with `probability` takes each of
    its four maps from a random sample of the batch. A shared decoder trained on such batches cannot
    infer one map from the others' latents (relief from the diffuse's brightness, as procedural
    materials teach) and has to decode each map from its own latent."""
    b = maps.shape[0]
    mixed = torch.rand(b, generator=gen) < probability
    source = torch.where(mixed, torch.randint(b, (4, b), generator=gen), torch.arange(b))  # (4, B)
    return torch.cat([maps[source[i].to(maps.device), 3 * i:3 * i + 3] for i in range(4)], 1)


def measured_metal_hues() -> torch.Tensor:
    """(32, 3) the Physically Based database's metals' F0 as hues: each row over its mean, so mean 1."""
    f0 = torch.tensor([m.f0 for m in database().values() if m.metal])
    return f0 / f0.mean(dim=1, keepdim=True)


def any_hues(count: int, gen: torch.Generator) -> torch.Tensor:
    """(count, 3) hues (mean 1) of uniform angle and uniform saturation, from grey up to a channel at 0."""
    angle = 2 * torch.pi * torch.rand(count, generator=gen)
    u, v = torch.tensor([1.0, -1.0, 0.0]) / 2 ** 0.5, torch.tensor([1.0, 1.0, -2.0]) / 6 ** 0.5  # span the chroma plane
    direction = angle.cos()[:, None] * u + angle.sin()[:, None] * v
    reach = 1 / (-direction).amax(dim=1, keepdim=True)  # where the lowest channel reaches 0
    return 1 + torch.rand(count, 1, generator=gen) * reach * direction


def measured_hues(count: int, gen: torch.Generator) -> torch.Tensor:
    """(count, 3) hues (mean 1): the database's metals', each at a random 0-2x saturation (beyond the
    database's gold, as some scans' gold is)."""
    hues = measured_metal_hues()
    hue = hues[torch.randint(len(hues), (count,), generator=gen)]
    return (1 + 2 * torch.rand(count, 1, generator=gen) * (hue - 1)).clamp(min=0)


def tint_speculars(maps: torch.Tensor, probability: float, gen: torch.Generator, spread: float = 0.35,
                   hues: Callable[[int, torch.Generator], torch.Tensor] | None = None) -> torch.Tensor:
    """(B, 12, H, W) packed maps -> the same, where each sample drawn with `probability` has its metal
    under another tint, weighted by how far the specular rises above any dielectric's (not at all below
    0.06, fully from 0.12: dark metals such as a weathered panel's 0.08 are tinted too), so a dielectric's
    specular stays as it was. The tint is the linear specular times a random colour gain (each channel
    within 1 +- `spread`, their mean 1), or its per-pixel grey times a hue drawn by `hues`
    (`measured_hues`, `any_hues`). A hue that would take a channel past 1 darkens the crop rather than
    flattening its pattern. The procedural metals' F0 are eight measured ones: without tints a VQ
    learns a specular as the nearest of eight colours (benchmarks/vq_metal_colours.py)."""
    b = maps.shape[0]
    tinted = torch.rand(b, generator=gen) < probability
    specular = srgb_to_linear((maps[:, 9:12].cpu().numpy() + 1) / 2)  # (B, 3, H, W) linear
    if hues is None:
        gain = 1 + spread * (2 * torch.rand(b, 3, generator=gen) - 1)
        target = specular * (gain / gain.mean(dim=1, keepdim=True)).numpy()[:, :, None, None]
    else:
        hue = hues(b, gen)
        target = specular.mean(axis=1, keepdims=True) * hue.numpy()[:, :, None, None]
        target /= np.maximum(target.max(axis=(1, 2, 3), keepdims=True), 1)  # darker, not clipped flat
    metal = np.clip((specular.max(axis=1, keepdims=True) - 0.06) / 0.06, 0, 1)  # dielectrics: 0.02-0.055
    out = linear_to_srgb(np.clip(specular + metal * (target - specular), 0, 1)) * 2 - 1
    maps = maps.clone()
    maps[tinted, 9:12] = torch.from_numpy(out).to(maps)[tinted]
    return maps


def collate_maps(items: list[dict]) -> dict:
    return {"maps": torch.stack([item["maps"] for item in items])}


def collate(items: list[dict]) -> dict:
    out = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out
