"""What a family returns (`Surface`) and the helpers the families share.

Every pattern is built from wrap-around noise and cells, so every map tiles by construction.
Patterns are drawn in texture units (a brick is 1/8 of the texture at any size); detail sits at
the scales a 256 px texture shows (a few to tens of texels), not per texel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..noise import fbm

# Real dielectrics (stone, wood, plastics, fabric) reflect about 4 % at normal incidence: F0 0.04,
# 0.239 in the encoded specular maps of MatFuse's training data. Metals reflect their colour.
DIELECTRIC_SPECULAR = 0.239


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

