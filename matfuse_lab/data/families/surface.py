"""What a family returns (`Surface`) and the helpers the families share.

Every pattern is built from wrap-around noise and cells, so every map tiles by construction.
Patterns are drawn in texture units (a brick is 1/8 of the texture at any size); detail sits at
the scales a 256 px texture shows (a few to tens of texels), not per texel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from matfuse_usd.maps import linear_to_srgb
from ..noise import fbm

# Real dielectrics (stone, wood, plastics, fabric) reflect about 4 % at normal incidence: F0 0.04,
# 0.239 in the encoded specular maps of MatFuse's training data. Metals reflect their colour.
DIELECTRIC_SPECULAR = 0.239

# Metals' reflectance at normal incidence (F0, linear RGB), as published for physically based
# shading (Hoffman, "Physics and Math of Shading", SIGGRAPH 2015 course; Real-Time Rendering 4th
# ed., table 9.2). Steel is taken as iron; brass as the course's yellow alloy. A metal's colour is its
# specular; its diffuse is (almost) black.
METALS_F0 = {
    "steel": (0.562, 0.565, 0.578), "iron": (0.562, 0.565, 0.578), "aluminium": (0.913, 0.922, 0.924),
    "chrome": (0.549, 0.556, 0.554), "silver": (0.972, 0.960, 0.915), "gold": (1.000, 0.766, 0.336),
    "brass": (0.910, 0.778, 0.423), "copper": (0.955, 0.638, 0.538),
}


@dataclass
class Surface:
    albedo: np.ndarray  # (H, W, 3) sRGB
    height: np.ndarray  # (H, W) in [0, 1]
    roughness: np.ndarray  # (H, W) linear
    specular: np.ndarray  # (H, W, 3) sRGB
    bump: float  # normal strength: height range in texels at 256 px
    words: list[str] = field(default_factory=list)  # adjectives for the caption
    noun: str = ""
    micro: float = 1.5  # relief of the micro detail added on top (texels at 256 px)
    metal: str = ""  # the bare metal's name (METALS_F0) where the surface shows one


def metal_colour(rng, name: str, amount: float = 0.01) -> np.ndarray:
    """A named metal's specular colour, sRGB-encoded as the maps store it, varied a little."""
    return jitter(rng, linear_to_srgb(np.asarray(METALS_F0[name], np.float32)), amount)


def random_metal(rng) -> str:
    return str(rng.choice(sorted(METALS_F0)))


def jitter(rng, rgb, amount=0.08):
    return np.clip(np.asarray(rgb, np.float32) + rng.normal(0, amount, 3).astype(np.float32), 0.02, 0.98)


def lerp(a, b, t):
    """a..b by t; a (H, W) t blends colour images or constant colours channel-wise."""
    t = np.asarray(t, np.float32)
    if t.ndim == 2 and (np.ndim(a) == 3 or np.ndim(b) == 3 or np.ndim(a) == 1 or np.ndim(b) == 1):
        t = t[..., None]
    return a * (1 - t) + b * t


def const(size, rgb):
    return np.broadcast_to(np.asarray(rgb, np.float32), (size, size, 3)).copy()


def dielectric(rng, size):
    """A non-metal's specular map: constant near F0 0.04, varying a little from material to material."""
    return const(size, [np.clip(rng.normal(DIELECTRIC_SPECULAR, 0.012), 0.2, 0.28)] * 3)


def wear(rng, size, amount):
    """A worn-patch mask in [0, 1] (1 = worn)."""
    return np.clip((fbm(rng, size, 4, 4) - (1 - amount)) * 4, 0, 1)


def grid(size):
    """(y, x) texture coordinates in [0, 1), each (H, W)."""
    return np.mgrid[0:size, 0:size].astype(np.float32) / size


def ridged(rng, size, cells, octaves=5):
    """Ridged noise in [0, 1]: sharp crests where fbm crosses its middle (rock, bark, cracks)."""
    return 1 - np.abs(fbm(rng, size, cells, octaves) * 2 - 1)

