"""Real scanned materials (fixtures/real-pbr) as training data: photo -> maps crops, augmented.

Each material folder holds `color.png` (sRGB), `normal.png` (OpenGL), `roughness.png`, and where the
source had them `metalness.png` and `height.png` (manifest.json names each one's family). A crop is
taken at a random scale, turned by a multiple of 90 degrees and flipped with its normal vectors
turned to match, and its colour given another exposure and white balance (in linear light).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from matfuse_usd.maps import DIELECTRIC_F0, MaterialMaps, linear_to_srgb, srgb_to_linear
from matfuse_usd.textures import read_image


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
                zoom: float = 1.5, exposure: bool = True) -> dict[str, np.ndarray]:
    """One augmented `size`^2 crop: {"color", "normal", "roughness", "metalness", "height", "has_height"}.
    Its side spans `size` to `zoom` x `size` scan pixels: photos are estimated at their own
    resolution, so most crops are near the scan's scale, a few shrunk (a coarser photo). `exposure`:
    the colour under another exposure and white balance (a photo's; not for albedo targets)."""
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
    if exposure:
        linear = srgb_to_linear(maps["color"]) * rng.uniform(0.6, 1.6) * rng.uniform(0.85, 1.15, size=3)
        maps["color"] = linear_to_srgb(linear)
    maps["has_height"] = np.float32(material.height is not None)
    return maps


def tint_metal(color: np.ndarray, metalness: np.ndarray, rng: np.random.Generator,
               spread: float = 0.35) -> np.ndarray:
    """`color` (sRGB) with its metal under another tint: the linear albedo times a random colour gain
    (each channel within 1 +- `spread`, their mean 1) where metallic, the dielectric parts as they
    were. A metal's colour is its specular's, and the scans' metals are mostly grey steels: tinted
    copies (brass, blue-grey anodised panels) teach a VQ that a specular has a hue to keep."""
    gain = rng.uniform(1 - spread, 1 + spread, size=3)
    gain /= gain.mean()
    tinted = srgb_to_linear(color) * (1 + metalness * (gain - 1))
    return linear_to_srgb(np.clip(tinted, 0, 1)).astype(np.float32)


def specular_workflow(color: np.ndarray, normal: np.ndarray, roughness: np.ndarray,
                      metalness: np.ndarray) -> MaterialMaps:
    """Scan maps -> the package's specular workflow, mixed in linear light: diffuse = albedo (1 - m),
    specular = lerp(0.04, albedo, m). `normal` holds unit vectors; the others are (H, W, C) in [0, 1]."""
    albedo = srgb_to_linear(color)
    diffuse = linear_to_srgb(albedo * (1 - metalness))
    specular = linear_to_srgb(DIELECTRIC_F0 * (1 - metalness) + albedo * metalness)
    return MaterialMaps(diffuse=np.clip(diffuse, 0, 1), normal=np.clip(normal * 0.5 + 0.5, 0, 1),
                        roughness=np.clip(roughness, 0, 1), specular=np.clip(specular, 0, 1))


def name_words(name: str) -> list[str]:
    """A scan's name as words: "WoodFloor012_herringbone_parquet" -> ["wood", "floor", "herringbone",
    "parquet"]; catalogue numbers and one-letter suffixes dropped."""
    spaced = re.sub(r"(?<=[a-z])(?=[A-Z])|[_\-\d]+", " ", name)
    return [w.lower() for w in spaced.split() if len(w) > 1]


def real_caption(material: RealMaterial) -> str:
    """A caption in the procedural captions' order (words, colour, noun): the scan's name words, its
    colour word (procedural.colour_word of its base colour, as procedural captions name theirs) where
    the name has none, its family last; then the Physically Based database's name for what the
    caption reads as, where that names a measured material and the caption does not already."""
    from matfuse_usd.priors.lexicon import MODIFIERS
    from matfuse_usd.priors.reading import read_prompt
    from .procedural import colour_word
    family = material.family
    words = [w for w in dict.fromkeys(name_words(material.name.split("__")[-1]))
             if w.rstrip("s") != family.rstrip("s")]
    # a colour as the prompt reader reads one ("cream", "red"; "grass" and "sand" are materials) or a shade
    measured = read_prompt(" ".join([*words, family])).material  # before a colour word joins ("steel grey")
    if not any(w in MODIFIERS or read_prompt(w).colours for w in words):
        words.append(colour_word(material.color.reshape(-1, 3).mean(axis=0)))
    caption = " ".join([*words, family])
    name = re.sub(r"\s*\(.*\)", "", measured.name).lower() if measured is not None else ""
    if measured is not None and measured.measured and name not in caption:
        caption += f", {name}"
    return caption
