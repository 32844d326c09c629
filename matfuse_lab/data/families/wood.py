"""Wood: planks, parquet and bark."""

from __future__ import annotations

import numpy as np

from ..noise import fbm, stretched_noise
from .surface import Surface, dielectric, grid, jitter, lerp, ridged, wear


def wood_planks(rng, size):
    planks = int(rng.choice([3, 4, 5, 6, 8]))
    y, x = grid(size)
    row = np.floor(y * planks).astype(int)
    fy = y * planks - row
    offset = rng.random(planks)[row]
    warp = fbm(rng, size, 4, 3)
    rings = np.sin((fy * 6 + warp * 3 + offset * 10) * np.pi * rng.uniform(1.5, 3)) * 0.5 + 0.5
    grain = stretched_noise(rng, size, 4, 64)
    base = jitter(rng, rng.choice([[0.55, 0.35, 0.18], [0.35, 0.2, 0.1], [0.75, 0.58, 0.38], [0.25, 0.16, 0.1]]), 0.06)
    dark = base * 0.6
    wood = lerp(base, dark, np.clip(rings * 0.6 + grain * 0.4, 0, 1))
    wood = wood * (0.85 + 0.3 * rng.random(planks)[row])[..., None].astype(np.float32)
    # End joints: each plank row has a seam at its own offset.
    joint = np.abs(((x + offset) % 0.5) - 0.25) > 0.245
    gap = (np.minimum(fy, 1 - fy) < 0.03) | joint
    albedo = np.where(gap[..., None], wood * 0.35, wood)
    height = np.where(gap, 0.0, 0.8 + 0.2 * grain)
    varnish = rng.random() < 0.4
    rough = np.where(gap, 0.9, (0.3 if varnish else 0.7) + 0.15 * grain)
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(3, 6),
                   ["polished"] if varnish else ["old"], "wooden planks")




def parquet(rng, size):
    """Basket weave: squares of parallel strips, alternating direction like a chequerboard."""
    n = int(rng.choice([2, 4, 4, 6]))
    strips = int(rng.choice([3, 4, 5]))
    y, x = grid(size)
    cy, cx = np.floor(y * n), np.floor(x * n)
    fy, fx = y * n - cy, x * n - cx
    across = ((cy + cx) % 2).astype(bool)  # strips run along y in these squares
    pos = np.where(across, fx, fy) * strips
    strip = np.floor(pos)
    grain = np.where(across, stretched_noise(rng, size, 4, 64).T, stretched_noise(rng, size, 4, 64))
    ids = ((cy * n + cx) * strips + strip).astype(int)
    base = jitter(rng, rng.choice([[0.6, 0.4, 0.22], [0.75, 0.58, 0.38], [0.4, 0.25, 0.14], [0.8, 0.7, 0.55]]), 0.05)
    tint = (0.8 + 0.35 * rng.random(n * n * strips))[ids].astype(np.float32)
    wood = lerp(base, base * 0.65, grain) * tint[..., None]
    edge = np.minimum(np.minimum(pos - strip, 1 - (pos - strip)) / strips,
                      np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)))
    gap = edge < 0.012
    albedo = np.where(gap[..., None], wood * 0.4, wood)
    varnish = rng.random() < 0.6
    height = np.where(gap, 0.1, 0.8 + 0.1 * grain)
    rough = np.where(gap, 0.9, (0.25 if varnish else 0.6) + 0.15 * grain)
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(2, 4),
                   ["varnished"] if varnish else ["matte"], "parquet")


def bark(rng, size):
    ridges = ridged(rng, size, 2, 3)  # broad plates of bark, broken by the furrows below
    furrows = 1 - np.abs(stretched_noise(rng, size, int(rng.choice([3, 4, 6])), int(rng.choice([12, 16, 24]))).T * 2 - 1)
    fine = fbm(rng, size, 32, 2)
    height = np.clip(0.6 * furrows ** rng.uniform(1.5, 3) + 0.25 * ridges + 0.15 * fine, 0, 1)
    base = jitter(rng, rng.choice([[0.35, 0.28, 0.22], [0.45, 0.42, 0.38], [0.25, 0.18, 0.12], [0.55, 0.5, 0.45]]), 0.04)
    albedo = base * (0.4 + 0.8 * height)[..., None]
    lichen = wear(rng, size, rng.uniform(0, 0.5)) * (fine > 0.5)
    albedo = lerp(albedo, jitter(rng, [0.5, 0.55, 0.35], 0.05), lichen)
    rough = 0.95 - 0.1 * height
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(8, 14),
                   ["lichen-covered"] if lichen.mean() > 0.05 else ["rough"], "tree bark")
