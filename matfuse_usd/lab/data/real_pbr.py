"""Real scanned materials (fixtures/real-pbr) as training data: photo -> maps crops, augmented.

Each material folder holds `color.png` (sRGB), `normal.png` (OpenGL), `roughness.png`, and where the
source had them `metalness.png` and `height.png` (manifest.json names each one's family). A crop is
taken at a random scale, turned by a multiple of 90 degrees and flipped with its normal vectors
turned to match, and its colour given another exposure and white balance (in linear light).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ...maps import linear_to_srgb, srgb_to_linear
from ...textures import read_image


@dataclass
class RealMaterial:
    name: str
    family: str
    color: np.ndarray  # (H, W, 3) sRGB
    normal: np.ndarray  # (H, W, 3) unit vectors, OpenGL (+Y up)
    roughness: np.ndarray  # (H, W, 1)
    metalness: np.ndarray  # (H, W, 1); zeros where the source had none (a dielectric)
    height: np.ndarray | None  # (H, W, 1), zero mean and unit spread; None where the source had none


def load_real_pbr(folder: str | Path) -> list[RealMaterial]:
    folder = Path(folder)
    out = []
    for entry in json.loads((folder / "manifest.json").read_text()):
        path = folder / entry["folder"]
        color = read_image(path / "color.png")[..., :3]
        normal = read_image(path / "normal.png")[..., :3] * 2 - 1
        normal /= np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-6)
        grey = lambda name: read_image(path / name)[..., :1] if (path / name).is_file() else None  # noqa: E731
        metal = grey("metalness.png")
        height = grey("height.png")
        if height is not None:
            height = (height - height.mean()) / max(float(height.std()), 1e-4)
        out.append(RealMaterial(entry["folder"], entry["family"], color.astype(np.float32), normal.astype(np.float32),
                                grey("roughness.png"), metal if metal is not None else np.zeros_like(color[..., :1]),
                                height))
    return out


def procedural_material(seed: int, size: int = 256) -> RealMaterial:
    """A procedural material (lab/data/procedural.py) in the scans' form: its metallic workflow's
    base colour as the photo, its normal, roughness, metalness and height."""
    from .procedural import procedural_maps
    maps, height, _, family = procedural_maps(seed, size, variants=True)
    colour, metal, _ = maps.to_metallic_roughness()
    normal = maps.normal * 2 - 1
    normal /= np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-6)
    height = (height - height.mean()) / max(float(height.std()), 1e-4)
    return RealMaterial(f"procedural-{seed}", f"procedural {family}", colour.astype(np.float32),
                        normal.astype(np.float32), maps.roughness, (metal > 0.5).astype(np.float32),
                        height[..., None].astype(np.float32))


def family_folds(materials: list[RealMaterial], folds: int = 4) -> list[list[str]]:
    """Material names in `folds` groups, whole families to a group (largest families spread first)."""
    families: dict[str, list[str]] = {}
    for m in materials:
        families.setdefault(m.family, []).append(m.name)
    groups = [[] for _ in range(folds)]
    for family in sorted(families, key=lambda f: (-len(families[f]), f)):
        min(groups, key=len).extend(families[family])
    return groups


def turn(maps: dict[str, np.ndarray], quarter_turns: int, flip: bool) -> dict[str, np.ndarray]:
    """Maps turned counter-clockwise by `quarter_turns` (as shown, row 0 at the top) and mirrored left
    to right after, normals turned with them: a quarter turn takes (x, y) to (-y, x)."""
    out = {}
    for name, image in maps.items():
        image = np.rot90(image, quarter_turns)
        if flip:
            image = image[:, ::-1]
        out[name] = image
    n = out["normal"].copy()
    for _ in range(quarter_turns % 4):
        n[..., 0], n[..., 1] = -n[..., 1].copy(), n[..., 0].copy()
    if flip:
        n[..., 0] = -n[..., 0]
    out["normal"] = n
    return {k: np.ascontiguousarray(v) for k, v in out.items()}


def sample_crop(material: RealMaterial, rng: np.random.Generator, size: int = 128,
                zoom: float = 1.5) -> dict[str, np.ndarray]:
    """One augmented `size`^2 crop: {"color", "normal", "roughness", "metalness", "height", "has_height"}.
    Its side spans `size` to `zoom` x `size` scan pixels: photos are estimated at their own
    resolution, so most crops are near the scan's scale, a few shrunk (a coarser photo)."""
    side = material.color.shape[0]
    crop = int(rng.integers(size, min(side, int(size * zoom)) + 1)) if side > size else side
    y, x = (int(v) for v in rng.integers(0, side - crop + 1, size=2))
    maps = {"color": material.color, "normal": material.normal, "roughness": material.roughness,
            "metalness": material.metalness,
            "height": material.height if material.height is not None else np.zeros_like(material.roughness)}
    maps = {k: v[y:y + crop, x:x + crop] for k, v in maps.items()}
    if crop != size:
        maps = {k: cv2.resize(v, (size, size), interpolation=cv2.INTER_AREA).reshape(size, size, -1)
                for k, v in maps.items()}
        maps["normal"] /= np.maximum(np.linalg.norm(maps["normal"], axis=2, keepdims=True), 1e-6)
        # the slopes stay the surface's: a wider crop resampled down keeps its normals, not its height steps
    maps = turn(maps, int(rng.integers(4)), bool(rng.integers(2)))
    linear = srgb_to_linear(maps["color"]) * rng.uniform(0.6, 1.6) * rng.uniform(0.85, 1.15, size=3)
    maps["color"] = linear_to_srgb(linear)
    maps["has_height"] = np.float32(material.height is not None)
    return maps
