"""Prompts as artists type them, scored automatically: family, colour word, metal, adjective.

Each prompt names what its material must show. Scoring:
- family: the eval's family classifier takes the sample for the family named;
- colour word: the diffuse's mean colour in CIE Lab (lightness, chroma, hue angle) falls in the
  word's region (`COLOUR_REGIONS`);
- metal: the specular map carries the metal (encoded mean above a dielectric's 0.239 by a margin),
  with the metal's hue (neutral for iron, steel, aluminium, chrome, silver; yellow for gold and
  brass; orange-red for copper), and the diffuse is dark, as the specular workflow requires;
- adjective, against the same prompt without it (same seed): wet is glossier (lower mean
  roughness) and darker, mossy greener (share of green texels), cracked has more edges (Canny
  density of the diffuse).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage.color import rgb2lab

from matfuse_usd.palette_sketch import extract_sketch
from .data.procedural import FAMILY_NAMES
from matfuse_usd.maps import MaterialMaps
from matfuse_usd.request import MaterialRequest

# Lab regions of the colour words: (L range, chroma range, hue range in degrees (may wrap past 360)).
COLOUR_REGIONS = {
    "red": ((15, 70), (20, 200), (345, 50)), "orange": ((35, 85), (25, 200), (40, 80)),
    "yellow": ((55, 100), (25, 200), (70, 110)), "green": ((15, 90), (12, 200), (100, 175)),
    "teal": ((15, 80), (10, 200), (170, 240)), "blue": ((10, 80), (12, 200), (225, 300)),
    "purple": ((10, 70), (12, 200), (290, 345)), "pink": ((50, 95), (12, 200), (330, 30)),
    "brown": ((10, 55), (8, 60), (25, 95)), "beige": ((58, 95), (6, 40), (45, 105)),
    "white": ((75, 101), (0, 15), (0, 360)), "grey": ((30, 75), (0, 10), (0, 360)),
    "black": ((0, 28), (0, 20), (0, 360)),
}
NEUTRAL_METALS = ("steel", "iron", "aluminium", "chrome", "silver")
METAL_HUES = {"gold": (60, 100), "brass": (60, 105), "copper": (25, 70)}  # degrees, of the specular
METALLIC_SPECULAR = 0.4  # encoded specular mean above which a texel reflects as a metal (dielectric 0.239)


@dataclass(frozen=True)
class Prompt:
    text: str
    family: str | None = None  # FAMILY_NAMES
    colour: str | None = None  # COLOUR_REGIONS
    metal: str | None = None  # NEUTRAL_METALS or METAL_HUES
    adjective: str | None = None  # wet, mossy, cracked: compared with `base`
    base: str | None = None


P = Prompt
PROMPTS = (
    # colour words on dielectrics
    P("red ceramic tiles", "square_tiles", "red"), P("blue ceramic tiles", "square_tiles", "blue"),
    P("green glazed tiles", "glazed_ceramic", "green"), P("teal hexagonal tiles", "hex_tiles", "teal"),
    P("yellow woven fabric", "woven_fabric", "yellow"), P("purple velvet", "velvet", "purple"),
    P("green velvet", "velvet", "green"), P("red carpet", "carpet", "red"), P("blue carpet", "carpet", "blue"),
    P("black leather", "leather", "black"), P("brown leather", "leather", "brown"),
    P("white marble", "marble", "white"), P("black marble", "marble", "black"),
    P("pink plaster", "plaster_concrete", "pink"), P("white plaster", "plaster_concrete", "white"),
    P("grey concrete", "plaster_concrete", "grey"), P("orange terracotta tiles", "roof_tiles", "orange"),
    P("beige sand", "sand", "beige"), P("black asphalt", "asphalt", "black"),
    P("green painted metal", "painted_metal", "green"), P("blue painted metal", "painted_metal", "blue"),
    P("red brick wall", "bricks", "red"), P("pink terrazzo", "terrazzo", "pink"),
    P("white terrazzo", "terrazzo", "white"),
    # metals, named by their metal
    P("brushed steel", "metal_plates", metal="steel"), P("polished steel plates", "metal_plates", metal="steel"),
    P("gold foil", "metal_plates", metal="gold"), P("gold metal plates", "metal_plates", metal="gold"),
    P("brass plate", "metal_plates", metal="brass"), P("copper sheet", "metal_plates", metal="copper"),
    P("copper metal plates", "metal_plates", metal="copper"), P("aluminium sheet", "metal_plates", metal="aluminium"),
    P("chrome metal", "metal_plates", metal="chrome"), P("silver metal plates", "metal_plates", metal="silver"),
    P("iron plates", "metal_plates", metal="iron"), P("galvanized steel corrugated sheet", "corrugated_metal",
                                                      metal="steel"),
    # adjectives, each against its base prompt
    P("wet cobblestones", "cobblestones", adjective="wet", base="cobblestones"),
    P("wet asphalt", "asphalt", adjective="wet", base="asphalt"),
    P("wet wooden planks", "wood_planks", adjective="wet", base="wooden planks"),
    P("wet sand", "sand", adjective="wet", base="sand"),
    P("mossy bricks", "bricks", adjective="mossy", base="bricks"),
    P("mossy cobblestones", "cobblestones", adjective="mossy", base="cobblestones"),
    P("mossy roof tiles", "roof_tiles", adjective="mossy", base="roof tiles"),
    P("mossy rock face", "rock_face", adjective="mossy", base="rock face"),
    P("cracked asphalt", "asphalt", adjective="cracked", base="asphalt"),
    P("cracked concrete", "plaster_concrete", adjective="cracked", base="concrete"),
    P("cracked plaster", "plaster_concrete", adjective="cracked", base="plaster"),
    P("cracked bricks", "bricks", adjective="cracked", base="bricks"),
    # free phrasing
    P("old red brick wall", "bricks", "red"), P("bricks, red, old", "bricks", "red"),
    P("a wall of weathered red bricks", "bricks", "red"), P("oak floorboards", "wood_planks"),
    P("herringbone parquet floor", "parquet"), P("worn leather", "leather"), P("tree bark texture", "bark"),
    P("lush green grass", "grass", "green"), P("beach sand", "sand"), P("forest moss", "moss", "green"),
    P("rusty metal sheet", "rusted_metal"), P("terracotta roof tiles", "roof_tiles", "orange"),
    P("polished marble floor", "marble"), P("granite rock face", "rock_face"), P("road asphalt", "asphalt"),
    P("cobblestone street", "cobblestones"), P("woven cloth", "woven_fabric"), P("shaggy rug", "carpet"),
    P("soil and gravel path", "soil_gravel"), P("glossy glazed ceramic", "glazed_ceramic"),
)


def mean_lab(rgb: np.ndarray) -> tuple[float, float, float]:
    """(L, chroma, hue degrees) of an sRGB image's mean Lab colour."""
    lab = rgb2lab(np.clip(rgb[..., :3], 0, 1)).reshape(-1, 3).mean(axis=0)
    return float(lab[0]), float(np.hypot(lab[1], lab[2])), float(np.degrees(np.arctan2(lab[2], lab[1])) % 360)


def _in(value: float, bounds: tuple[float, float], circular: bool = False) -> bool:
    lo, hi = bounds
    if circular and lo > hi:
        return value >= lo or value <= hi
    return lo <= value <= hi


def colour_matches(rgb: np.ndarray, word: str) -> bool:
    lightness, chroma, hue = mean_lab(rgb)
    l_range, c_range, h_range = COLOUR_REGIONS[word]
    return _in(lightness, l_range) and _in(chroma, c_range) and _in(hue, h_range, circular=True)


def metal_matches(maps: MaterialMaps, metal: str) -> bool:
    """The specular carries a metal of this hue and the diffuse is dark where it does."""
    specular = maps.specular.mean(axis=2)
    bare = specular > METALLIC_SPECULAR
    if bare.mean() < 0.5:
        return False
    if float(np.median(maps.diffuse[bare].mean(axis=1))) > 0.2:
        return False
    lightness, chroma, hue = mean_lab(maps.specular[bare][None])
    if metal in NEUTRAL_METALS:
        return chroma < 10
    return chroma >= 12 and _in(hue, METAL_HUES[metal])


def green_share(rgb: np.ndarray) -> float:
    lab = rgb2lab(np.clip(rgb, 0, 1))
    hue = np.degrees(np.arctan2(lab[..., 2], lab[..., 1])) % 360
    return float(((hue > 95) & (hue < 175) & (np.hypot(lab[..., 1], lab[..., 2]) > 8)).mean())


def adjective_shows(maps: MaterialMaps, base: MaterialMaps, adjective: str) -> bool:
    if adjective == "wet":
        return (maps.roughness.mean() < base.roughness.mean() - 0.03
                and mean_lab(maps.diffuse)[0] < mean_lab(base.diffuse)[0])
    if adjective == "mossy":
        return green_share(maps.diffuse) > green_share(base.diffuse) + 0.05
    if adjective == "cracked":
        return extract_sketch(maps.diffuse).mean() > 1.2 * extract_sketch(base.diffuse).mean()
    raise ValueError(f"no proxy for {adjective!r}")


def evaluate_prompts(pipe, classifier, seeds: int = 1, size: int = 256, prompts=PROMPTS, **settings) -> dict:
    """Scores of every prompt over `seeds` samples each (seeds 200..): shares of family, colour,
    metal and adjective hits, and one row per prompt."""
    texts = list(dict.fromkeys([p.text for p in prompts] + [p.base for p in prompts if p.base]))
    made = pipe([MaterialRequest(prompt=t, seed=200 + s, resolution=size, **settings)
                 for t in texts for s in range(seeds)], progress=False)
    samples = {t: made[i * seeds:(i + 1) * seeds] for i, t in enumerate(texts)}
    rows, hits = [], {"family": [], "colour": [], "metal": [], "adjective": []}
    for p in prompts:
        row = {"prompt": p.text}
        for s, maps in enumerate(samples[p.text]):
            found = {}
            if p.family:
                taken = FAMILY_NAMES[classifier.predict(maps)]
                found["family"] = bool(taken == p.family)
                row.setdefault("taken_for", []).append(taken)
            if p.colour:
                found["colour"] = bool(colour_matches(maps.diffuse, p.colour))
                row.setdefault("diffuse_lch", []).append([round(v, 1) for v in mean_lab(maps.diffuse)])
            if p.metal:
                found["metal"] = bool(metal_matches(maps, p.metal))
                row.setdefault("specular_lch", []).append([round(v, 1) for v in mean_lab(maps.specular)])
            if p.adjective:
                found["adjective"] = bool(adjective_shows(maps, samples[p.base][s], p.adjective))
            for kind, hit in found.items():
                hits[kind].append(hit)
                row.setdefault(f"{kind}_hits", []).append(hit)
        rows.append(row)
    shares = {k: float(np.mean(v)) if v else None for k, v in hits.items()}
    return {"family": shares["family"], "colour": shares["colour"], "metal": shares["metal"],
            "adjective": shares["adjective"], "counts": {k: len(v) for k, v in hits.items()},
            "prompts": len(prompts), "seeds": seeds, "rows": rows}
