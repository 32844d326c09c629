"""Procedural SVBRDF samples: maps, height, caption, palette, sketch and renders, deterministic per seed."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import uniform_filter
from skimage.color import deltaE_cie76, rgb2lab

from matfuse_usd.palette_sketch import extract_palette, extract_sketch, pad_palette
from matfuse_usd.maps import MaterialMaps
from matfuse_usd.render.svbrdf import render, sample_lighting
from matfuse_usd.textures import write_image
from .families import FAMILIES
from .families.surface import METALS_F0
from .noise import fbm, height_to_normal
from .variants import apply_variants, variant_rng

FAMILY_NAMES = tuple(FAMILIES)
# Colour words for captions, matched in Lab to the albedo's dominant colour.
COLOUR_WORDS = {
    "white": (0.92, 0.92, 0.9), "light grey": (0.7, 0.7, 0.7), "grey": (0.5, 0.5, 0.5),
    "dark grey": (0.25, 0.25, 0.26), "black": (0.07, 0.07, 0.07), "red": (0.65, 0.15, 0.12),
    "brown": (0.42, 0.26, 0.15), "beige": (0.8, 0.72, 0.58), "orange": (0.85, 0.45, 0.15),
    "yellow": (0.85, 0.78, 0.25), "green": (0.25, 0.5, 0.25), "blue": (0.2, 0.35, 0.65),
    "purple": (0.45, 0.25, 0.55), "pink": (0.9, 0.55, 0.65), "teal": (0.15, 0.5, 0.5),
}


@dataclass
class ProceduralSample:
    maps: MaterialMaps
    height: np.ndarray  # (H, W) the family's layout in [0, 1]; the normal map adds micro relief to it
    family: str
    caption: str
    palette: np.ndarray  # (5, 3) sRGB, the diffuse map's colours
    sketch: np.ndarray  # (H, W) binary, Canny on a diffuse-lit render
    renders: np.ndarray  # (N, H, W, 3) sRGB: diffuse then specular configurations
    seed: int


def procedural_maps(seed: int, size: int = 256, family: str | None = None, variants: bool = False):
    """-> (maps, height (size, size), surface, family): the seed's material alone, without renders;
    the same layout at any size (the families are drawn in texture units; a family's bump is its
    height range in texels at 256 px, so it is scaled to keep the surface's slopes at other sizes).
    `variants`: the seed may also take an adjective, a hue, more relief (`variants.py`)."""
    rng = np.random.default_rng(seed)
    family = family or FAMILY_NAMES[int(rng.integers(len(FAMILY_NAMES)))]
    surface = FAMILIES[family](rng, size)
    if variants:
        surface = apply_variants(variant_rng(seed), surface, family, size)
    height = np.clip(surface.height, 0, 1).astype(np.float32)
    detailed, roughness = _micro_detail(rng, surface, height, size)
    maps = MaterialMaps(diffuse=np.clip(surface.albedo, 0, 1),
                        normal=height_to_normal(detailed, surface.bump * size / 256),
                        roughness=np.clip(roughness, 0.02, 1)[..., None], specular=np.clip(surface.specular, 0, 1))
    return maps, height, surface, family


def _micro_detail(rng, surface, height, size):
    """-> (height with micro relief, roughness tied to the height), both (size, size).

    Real materials carry fine normal detail on top of their layout: relief at 16, 32 and 64 cells
    per texture, `surface.micro` texels deep (at 256 px). Roughness follows the height: cavities,
    where dirt and wear collect, are rougher; raised, polished spots smoother."""
    micro = fbm(rng, size, 16, 3, persistence=0.8) - 0.5
    detailed = height + micro * surface.micro / max(surface.bump, 1e-3)
    local = uniform_filter(detailed, size=max(3, round(6 * size / 256)) | 1, mode="wrap")
    roughness = np.asarray(surface.roughness, np.float32) + np.clip(local - detailed, -0.1, 0.1)
    return detailed.astype(np.float32), roughness


def generate(seed: int, size: int = 256, family: str | None = None, renders: int = 2,
             variants: bool = False) -> ProceduralSample:
    """One sample; the same seed (and size) gives the same sample."""
    maps, height, surface, family = procedural_maps(seed, size, family, variants)
    return _sample(maps, height, surface, family, seed, renders)


def generate_crops(seed: int, density: int, crops: int, size: int = 256, renders: int = 2) -> list[ProceduralSample]:
    """`crops` samples of `size` px cut at random places from the seed's material rendered at
    `density` x `size` px: the same material, `density` times closer (a texel density the
    detail pass of a large extent-1 map draws at)."""
    maps, height, surface, family = procedural_maps(seed, size * density)
    rng = np.random.default_rng([seed, density])
    out = []
    for y, x in rng.integers(0, size * (density - 1) + 1, (crops, 2)):
        window = np.s_[y:y + size, x:x + size]
        cut = MaterialMaps(**{name: arr[window] for name, arr in maps.items()})
        out.append(_sample(cut, height[window], surface, family, seed, renders))
    return out


def _sample(maps: MaterialMaps, height, surface, family: str, seed: int, renders: int) -> ProceduralSample:
    packed = torch.from_numpy(maps.to_packed())[None]
    gen = torch.Generator().manual_seed(seed)
    images = []
    for i in range(renders):
        light, view, power = sample_lighting(1, gen, specular=bool(i % 2))
        images.append(render(packed, light, view, power, ambient=0.05)[0].permute(1, 2, 0).numpy())
    images = np.stack(images)
    return ProceduralSample(maps=maps, height=height, family=family, caption=caption(surface, maps),
                            palette=pad_palette(extract_palette(maps.diffuse)), sketch=extract_sketch(images[0]),
                            renders=images, seed=seed)


def caption(surface, maps: MaterialMaps) -> str:
    words = list(surface.words)
    rough = float(maps.roughness.mean())
    if rough < 0.3 and not {"shiny", "polished"} & set(words):
        words.append("shiny")
    elif rough > 0.75 and "rough" not in words:
        words.append("rough")
    # A bare metal is named by its metal ("gold", "copper"), the word artists use, not by a colour.
    if surface.metal and float((maps.specular.mean(axis=2) > 0.45).mean()) > 0.5:
        return " ".join([*words, surface.metal, surface.noun])
    base_colour = maps.to_metallic_roughness()[0]  # a metal's colour is its specular, not its diffuse
    return " ".join([*words, colour_word(extract_palette(base_colour, colours=1)[0]), surface.noun])


def caption_parts(caption: str) -> tuple[list[str], str, str]:
    """A procedural caption -> (its adjectives, its colour word or metal, its noun):
    "crushed rough red velvet" -> (["crushed", "rough"], "red", "velvet")."""
    words = caption.split()
    slot_words = sorted([*COLOUR_WORDS, *METALS_F0], key=len, reverse=True)  # "light grey" before "grey"
    for i in range(len(words)):
        for colour in slot_words:
            n = len(colour.split())
            if words[i:i + n] == colour.split() and i + n < len(words):
                return words[:i], colour, " ".join(words[i + n:])
    raise ValueError(f"{caption!r} has no colour word before its noun: not a procedural caption")


def short_captions(caption: str) -> list[str]:
    """A caption's shortest wordings, as users type prompts: "crushed rough red velvet" ->
    ["velvet", "red velvet"] (its noun, then its colour word and noun; see `caption`)."""
    _, colour, noun = caption_parts(caption)
    return [noun, f"{colour} {noun}"]


def caption_wordings(caption: str) -> list[str]:
    """The ways an artist may word a caption, always WORDINGS of them: the two short ones, then
    paraphrases: "old red bricks" -> [..., "bricks, red, old", "red bricks, old",
    "a surface of old red bricks", "old red brick wall"] (the last with the noun's synonym)."""
    adjectives, colour, noun = caption_parts(caption)
    described = " ".join([*adjectives, colour])
    listed = ", ".join([noun, colour, *adjectives])
    return [*short_captions(caption), listed, f"{colour} {noun}, {' '.join(adjectives) or colour}",
            f"a surface of {described} {noun}", f"{described} {_NOUN_SYNONYMS.get(noun, noun)}"]


WORDINGS = 6
# A second name for a noun, as artists also say it.
_NOUN_SYNONYMS = {
    "bricks": "brick wall", "square tiles": "tiled floor", "hexagonal tiles": "hex tiles", "marble": "marble slab",
    "cobblestones": "cobblestone street", "metal plates": "sheet metal", "woven fabric": "cloth",
    "leather": "leather hide", "plaster": "plaster wall", "concrete": "concrete wall", "roof tiles": "tiled roof",
    "asphalt": "road surface", "corrugated metal": "corrugated sheet", "painted metal": "painted steel",
    "rusted metal": "rusty metal", "sand": "beach sand", "grass": "lawn", "moss": "moss cover",
    "rock face": "cliff rock", "tree bark": "bark", "carpet": "rug", "velvet": "velvet cloth",
}


def colour_word(rgb) -> str:
    names = list(COLOUR_WORDS)
    lab = rgb2lab(np.asarray([list(COLOUR_WORDS.values())], np.float32))[0]
    d = deltaE_cie76(lab, rgb2lab(np.asarray(rgb, np.float32)[None, None])[0])
    return names[int(np.argmin(d))]


def write_sample(sample: ProceduralSample, folder: str | Path) -> Path:
    """The official MatFuse dataset layout: the four maps, sketch.png, renders/, metadata.json."""
    folder = Path(folder)
    for name, arr in sample.maps.items():
        write_image(folder / f"{name}.png", arr)
    write_image(folder / "sketch.png", sample.sketch)
    for i, img in enumerate(sample.renders):
        write_image(folder / "renders" / f"render_{i:02d}.png", img)
    meta = {"tags": sample.caption.split(), "caption": sample.caption, "family": sample.family,
            "palette": np.round(sample.palette, 5).tolist(), "seed": sample.seed}
    tmp = folder / ".metadata.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1) + "\n")
    tmp.replace(folder / "metadata.json")
    return folder


def write_dataset(root: str | Path, seeds, size: int = 256) -> list[Path]:
    return [write_sample(generate(s, size), Path(root) / f"{s:06d}") for s in seeds]
