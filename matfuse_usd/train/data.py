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
        return ProceduralDataset(parse_seeds(cfg.train_seeds), size=cfg.size, crop=crop)
    return FolderDataset(cfg.data, layout=cfg.layout, crop=crop)


def collate(items: list[dict]) -> dict:
    out = {}
    for key in items[0]:
        values = [item[key] for item in items]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out
