"""`apply_reading`: generated maps made to agree with what the prompt says, keeping their structure.

In the specular workflow a bare metal has a black diffuse and reflects its measured F0; a
dielectric reflects a grey F0 from its IOR (0.04 at n = 1.5), never a coloured one, the same all
over. The generated maps keep their say in where and how much: the specular's own variation
(scratches, grime) modulates a metal's measured F0, a partly bare metal (rusty, painted) is metal
only where the generated maps show bare metal, and roughness keeps its generated variation inside
the finish's range.
"""

from __future__ import annotations

import numpy as np

from ..maps import MaterialMaps, linear_to_srgb, srgb_to_linear
from .reading import PromptReading

VARIATION = 0.5  # share of the generated specular's relative variation kept in the measured F0
VARIATION_RANGE = (0.5, 1.5)  # the modulation's bounds, as a factor of F0


def apply_reading(maps: MaterialMaps, reading: PromptReading) -> MaterialMaps:
    """`maps` with the specular (and a metal's diffuse) of `reading`'s material and its roughness
    range; maps the reading says nothing about are returned as they are."""
    changes = {}
    material = reading.material
    if material is not None:
        diffuse, specular = srgb_to_linear(maps.diffuse), srgb_to_linear(maps.specular)
        luminance = specular.mean(axis=2, keepdims=True)  # (H, W, 1)
        # (H, W, 1) share of bare metal: 1 for a plain metal; a rusty or painted one where its maps show metal
        bare = np.zeros_like(luminance) if not material.metal else (
            _bare_metal(maps) if reading.partial_metal else np.ones_like(luminance))
        # a dielectric's F0 is its IOR's, the same all over (as real scans' specular maps are)
        dielectric = np.full_like(luminance, ((material.ior - 1) / (material.ior + 1)) ** 2)
        if material.metal:
            metal = _modulated(np.asarray(material.f0, np.float32), _relative(luminance, bare))
            specular = dielectric * (1 - bare) + metal * bare
            changes["diffuse"] = np.where(bare > 0, linear_to_srgb(diffuse * (1 - bare)), maps.diffuse)
        else:
            specular = np.repeat(dielectric, 3, axis=2)
        changes["specular"] = linear_to_srgb(specular)
    if reading.roughness is not None:
        changes["roughness"] = remap_roughness(maps.roughness, *reading.roughness)
    return maps.replace(**changes) if changes else maps


def remap_roughness(roughness: np.ndarray, low: float, high: float) -> np.ndarray:
    """Roughness moved into [low, high], its variation about its mean kept where it fits the range
    (scaled down where the generated spread, 2nd to 98th percentile, is wider)."""
    mean = float(roughness.mean())
    p2, p98 = np.percentile(roughness, (2, 98))
    scale = min(1.0, (high - low) / max(float(p98 - p2), 1e-6))
    return np.clip((low + high) / 2 + (roughness - mean) * scale, low, high).astype(np.float32)


def _relative(luminance: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(H, W, 1) luminance -> a factor around 1 (its mean where `weight` is) keeping part of its relative variation."""
    mean = float((luminance * weight).sum() / weight.sum()) if weight.sum() > 0 else float(luminance.mean())
    relative = luminance / max(mean, 1e-6)
    return np.clip(1 + VARIATION * (relative - 1), *VARIATION_RANGE).astype(np.float32)


def _modulated(f0: np.ndarray, modulation: np.ndarray) -> np.ndarray:
    """(H, W, 3) F0 varied by `modulation` (mean 1) keeping its mean: a channel with no room to brighten
    (gold's red, F0 1.0) varies its distance from 1 instead, so the mean stays the measured value."""
    room = f0 * VARIATION_RANGE[1] <= 1.0
    return np.where(room, f0 * modulation, 1 - (1 - f0) * (2 - modulation)).astype(np.float32)


def _bare_metal(maps: MaterialMaps) -> np.ndarray:
    """(H, W, 1) in [0, 1]: how metallic the generated maps are per texel (the metallic workflow's
    solve, MaterialMaps.to_metallic_roughness), sharpened so rust and paint stay dielectric."""
    metallic = maps.to_metallic_roughness()[1]
    return np.clip((metallic - 0.3) / 0.4, 0.0, 1.0).astype(np.float32)
