"""Dataset choice for the trainers: procedural seeds or a folder of materials."""

from __future__ import annotations

import torch

from ..data.datasets import FolderDataset, ProceduralDataset


def parse_seeds(text: str) -> range:
    """'0:2000' -> range(0, 2000)."""
    start, _, stop = text.partition(":")
    return range(int(start), int(stop))


def build_dataset(cfg, crop: int | None):
    if cfg.data == "procedural":
        return ProceduralDataset(parse_seeds(cfg.train_seeds), size=cfg.size, crop=crop, variants=cfg.variants)
    return FolderDataset(cfg.data, layout=cfg.layout, crop=crop)


def mix_maps(maps: torch.Tensor, probability: float, gen: torch.Generator) -> torch.Tensor:
    """(B, 12, H, W) packed maps -> the same, where each sample drawn with `probability` takes each of
    its four maps from a random sample of the batch. A shared decoder trained on such batches cannot
    infer one map from the others' latents (relief from the diffuse's brightness, as procedural
    materials teach) and has to decode each map from its own latent."""
    b = maps.shape[0]
    mixed = torch.rand(b, generator=gen) < probability
    source = torch.where(mixed, torch.randint(b, (4, b), generator=gen), torch.arange(b))  # (4, B)
    return torch.cat([maps[source[i].to(maps.device), 3 * i:3 * i + 3] for i in range(4)], 1)


def collate(items: list[dict]) -> dict:
    out = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out
