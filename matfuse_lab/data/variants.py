"""Variants of a family's surface, named in its caption: the adjectives and colours artists prompt with.

A variant changes the maps the way the word says (wet: darker and glossier; mossy: green in the
cavities; cracked: a crack network in height and albedo; ...), so a model trained on them learns
the word from what it does. Variants draw from their own random stream (`variant_rng`), so a
seed's family layout is the same with and without them.

Also here: colours over the whole hue circle for the families whose colour is a dye, glaze or
paint; relief spread towards what real scans show (their normals' median tilt is 3-18 degrees,
the families' alone about 5); a dielectric specular that varies across the surface within
physical bounds (F0 0.02-0.05), as scanned specular maps do.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
from skimage.color import lab2rgb, rgb2lab

from .families import FAMILIES
from .families.surface import DIELECTRIC_SPECULAR, Surface, jitter, lerp, ridged
from .noise import fbm

# Where each adjective applies, by the family's module (families/<group>.py).
ADJECTIVES = {
    "wet": ("masonry", "ground", "wood"),
    "mossy": ("masonry", "ground", "wood"),
    "cracked": ("masonry", "ground"),
    "stained": ("masonry", "wood", "textile"),
    "worn": ("masonry", "wood", "textile", "metal"),
    "polished": ("masonry", "wood", "metal"),
}
# Families an adjective makes no sense on (moss is not mossy, grass not cracked, rust not polished).
EXCLUDED = {"wet": {"grass", "moss"},
            "mossy": {"grass", "moss", "sand", "marble", "terrazzo", "glazed_ceramic", "square_tiles", "hex_tiles",
                      "parquet"}, "cracked": {"grass", "moss", "sand"},
            "polished": {"rusted_metal", "bark"}, "stained": set(), "worn": set()}
# Families whose colour is a dye, glaze or paint: any hue is plausible.
DYED = {"square_tiles", "hex_tiles", "glazed_ceramic", "woven_fabric", "velvet", "carpet", "leather",
        "plaster_concrete", "terrazzo"}
# Target colours for dyed families (sRGB), the caption's colour words (procedural.COLOUR_WORDS).
HUES = {"red": (0.65, 0.15, 0.12), "orange": (0.85, 0.45, 0.15), "yellow": (0.85, 0.78, 0.25),
        "green": (0.25, 0.5, 0.25), "teal": (0.15, 0.5, 0.5), "blue": (0.2, 0.35, 0.65),
        "purple": (0.45, 0.25, 0.55), "pink": (0.9, 0.55, 0.65), "brown": (0.42, 0.26, 0.15),
        "beige": (0.8, 0.72, 0.58), "white": (0.92, 0.92, 0.9), "black": (0.07, 0.07, 0.07)}
SPECULAR_RANGE = (0.20, 0.26)  # encoded: F0 about 0.03-0.05 linear, where real dielectrics sit


def variant_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, 7])


def apply_variants(rng: np.random.Generator, surface: Surface, family: str, size: int) -> Surface:
    """The surface with at most one adjective, maybe a new hue, relief and specular spread."""
    group = FAMILIES[family].__module__.rsplit(".", 1)[-1]
    if family in DYED and rng.random() < 0.5:
        surface = recolour(surface, HUES[str(rng.choice(list(HUES)))], rng)
    allowed = [a for a, groups in ADJECTIVES.items() if group in groups
               and family not in EXCLUDED[a] and a not in surface.words]
    if allowed and rng.random() < 0.6:
        adjective = str(rng.choice(allowed))
        surface = VARIANTS[adjective](rng, surface, size)
        surface = replace(surface, words=[w for w in surface.words if w not in CONTRADICTS[adjective]] + [adjective])
    if rng.random() < 0.6:  # relief: 1-3x the family's own, log-uniform
        k = float(np.exp(rng.uniform(0, np.log(3))))
        surface = replace(surface, bump=surface.bump * k, micro=surface.micro * k)
    if rng.random() < 0.5:
        surface = replace(surface, specular=vary_dielectric_specular(rng, surface.specular, size))
    return surface


def recolour(surface: Surface, rgb, rng) -> Surface:
    """The albedo moved in CIE Lab so its mean is `rgb` (jittered); its light and shade kept.
    Bare-metal texels (specular above a dielectric's) keep their colour."""
    lab = rgb2lab(np.clip(surface.albedo, 0, 1))
    dielectric = surface.specular.mean(axis=2) < 0.3
    target = rgb2lab(jitter(rng, rgb, 0.03)[None, None])[0, 0]
    shifted = lab - lab[dielectric].mean(axis=0) + target
    shifted[..., 0] = np.clip(lab[..., 0] - lab[dielectric, 0].mean() + target[0], 0, 100)
    with warnings.catch_warnings():  # colours shifted outside sRGB are clipped into it, as intended
        warnings.simplefilter("ignore", UserWarning)
        rgb = lab2rgb(shifted)
    albedo = np.where(dielectric[..., None], rgb, surface.albedo)
    return replace(surface, albedo=np.clip(albedo, 0, 1).astype(np.float32))


def vary_dielectric_specular(rng, specular: np.ndarray, size: int) -> np.ndarray:
    """Dielectric texels' specular varies softly across the surface, within SPECULAR_RANGE."""
    dielectric = np.abs(specular.mean(axis=2) - DIELECTRIC_SPECULAR) < 0.05
    level = rng.uniform(*SPECULAR_RANGE)
    varied = level + rng.uniform(0.005, 0.02) * (fbm(rng, size, 4, 4) - 0.5) * 2
    varied = np.clip(varied, *SPECULAR_RANGE)[..., None]
    return np.where(dielectric[..., None], varied, specular).astype(np.float32)


# --- the adjectives -------------------------------------------------------------------------
def _wet(rng, s: Surface, size):
    """Water darkens a porous surface (light enters and is absorbed) and makes it glossy;
    puddles collect in the low parts."""
    darker = np.clip(s.albedo, 0, 1) ** rng.uniform(1.2, 1.5)
    puddles = np.clip((0.45 - s.height) * 4, 0, 1) * (fbm(rng, size, 4, 3) > 0.45)
    rough = np.asarray(s.roughness, np.float32) * rng.uniform(0.25, 0.45) + 0.03
    return replace(s, albedo=darker.astype(np.float32), roughness=lerp(rough, 0.03, puddles))


def _mossy(rng, s: Surface, size):
    fuzz = fbm(rng, size, 32, 3)
    moss = np.clip((0.6 - s.height) * 3, 0, 1) * np.clip((fbm(rng, size, 4, 4) - 0.35) * 4, 0, 1)
    green = jitter(rng, [0.27, 0.38, 0.1], 0.03) * (0.75 + 0.5 * fuzz)[..., None]
    return replace(s, albedo=lerp(s.albedo, green, moss).astype(np.float32),
                   roughness=lerp(np.asarray(s.roughness, np.float32) + 0 * moss, 0.9, moss),
                   height=np.clip(s.height + 0.15 * moss * fuzz, 0, 1))


def _cracked(rng, s: Surface, size):
    cracks = np.clip((ridged(rng, size, int(rng.choice([2, 3, 4])), 4) - 0.93) * 20, 0, 1)
    return replace(s, albedo=(s.albedo * (1 - 0.65 * cracks[..., None])).astype(np.float32),
                   height=np.clip(s.height - 0.5 * cracks, 0, 1),
                   roughness=np.asarray(s.roughness, np.float32) + 0.15 * cracks)


def _stained(rng, s: Surface, size):
    blots = np.clip((fbm(rng, size, 4, 5) - 0.55) * 5, 0, 1) * rng.uniform(0.4, 0.7)
    stain = jitter(rng, [0.45, 0.38, 0.28], 0.05)
    return replace(s, albedo=(s.albedo * lerp(np.ones(3, np.float32), stain, blots)).astype(np.float32))


def _worn(rng, s: Surface, size):
    """Edges and raised parts rubbed lighter and smoother, the relief softened."""
    raised = np.clip((s.height - 0.5) * 2.5, 0, 1) * fbm(rng, size, 8, 3)
    return replace(s, albedo=lerp(s.albedo, np.clip(s.albedo * 1.25 + 0.05, 0, 1), raised).astype(np.float32),
                   roughness=np.asarray(s.roughness, np.float32) - 0.15 * raised, bump=s.bump * 0.7)


def _polished(rng, s: Surface, size):
    return replace(s, roughness=rng.uniform(0.05, 0.18) + 0.04 * fbm(rng, size, 16, 2), micro=s.micro * 0.3)


VARIANTS = {"wet": _wet, "mossy": _mossy, "cracked": _cracked, "stained": _stained, "worn": _worn,
            "polished": _polished}
# Words a family may already use that an adjective makes untrue.
CONTRADICTS = {"wet": {"rough", "dry", "matte"}, "polished": {"rough", "matte", "rusty", "brushed"},
               "worn": {"new"}, "cracked": {"smooth"}, "mossy": set(), "stained": set()}
