"""Ground and rock: soil and gravel, sand, grass, moss, rock faces."""

from __future__ import annotations

import numpy as np

from ..noise import fbm, voronoi
from .surface import Surface, dielectric, grid, jitter, lerp, ridged, wear


def soil_gravel(rng, size):
    ground = fbm(rng, size, 4, 6)
    n = int(rng.integers(80, 250))
    f1, _, nearest = voronoi(rng.random((n, 2)), size)
    radius = rng.uniform(0.25, 0.45) * size / np.sqrt(n)
    pebble = np.clip(1 - f1 / radius, 0, 1) ** 0.6 * (rng.random(n)[nearest] < rng.uniform(0.3, 0.9))
    soil = jitter(rng, rng.choice([[0.35, 0.25, 0.17], [0.5, 0.4, 0.3], [0.25, 0.2, 0.15]]), 0.04)
    stones = jitter(rng, [0.55, 0.53, 0.5], 0.06) * (0.7 + 0.5 * rng.random(n)[nearest])[..., None].astype(np.float32)
    albedo = lerp(soil * (0.7 + 0.5 * ground)[..., None], stones, (pebble > 0.05).astype(np.float32))
    height = 0.4 * ground + 0.6 * pebble
    return Surface(albedo, height, 0.85 + 0.1 * ground - 0.2 * pebble, dielectric(rng, size),
                   rng.uniform(6, 12), ["rough"], "soil and gravel")




def sand(rng, size):
    y, x = grid(size)
    ripples = int(rng.choice([0, 4, 6, 8, 12]))
    warp = fbm(rng, size, 2, 3)
    dunes = 0.5 + 0.5 * np.sin(2 * np.pi * (ripples * y + int(rng.integers(0, 3)) * x + 1.5 * warp)) if ripples else warp
    grains = fbm(rng, size, 64, 2)
    base = jitter(rng, rng.choice([[0.8, 0.7, 0.5], [0.7, 0.6, 0.45], [0.9, 0.87, 0.8], [0.3, 0.28, 0.27],
                                   [0.75, 0.5, 0.3]]), 0.04)
    albedo = base * (0.85 + 0.15 * dunes + 0.15 * (grains - 0.5))[..., None]
    height = 0.6 * dunes + 0.4 * grains
    return Surface(albedo, height, 0.9 - 0.05 * dunes, dielectric(rng, size), rng.uniform(3, 6) if ripples else 2.0,
                   ["rippled"] if ripples else ["fine"], "sand", 0.8)


def _blades(rng, size, count):
    """(size, size) in [0, 1]: `count` straight blades, each brighter towards its tip, drawn with wrap."""
    canvas = np.zeros((size, size), np.float32)
    length = rng.uniform(0.03, 0.08, count) * size
    angle = rng.uniform(0, np.pi, count)
    start = rng.random((count, 2)) * size
    depth = rng.random(count).astype(np.float32)  # later, higher blades cover lower ones
    steps = np.linspace(0, 1, max(2, int(0.08 * size) * 2), dtype=np.float32)
    rows = (start[:, :1] + np.sin(angle)[:, None] * length[:, None] * steps).astype(int) % size
    cols = (start[:, 1:] + np.cos(angle)[:, None] * length[:, None] * steps).astype(int) % size
    values = (0.4 + 0.6 * depth[:, None]) * (0.5 + 0.5 * steps)
    for dr in range(max(1, round(size / 256))):  # blades stay about a texel wide at 256 px
        np.maximum.at(canvas, ((rows + dr) % size, cols), values)
    return canvas


def grass(rng, size):
    blades = _blades(rng, size, int(rng.integers(2500, 5000)))
    clumps = fbm(rng, size, 8, 3)
    height = np.clip(0.75 * blades + 0.25 * clumps, 0, 1)
    green = jitter(rng, rng.choice([[0.2, 0.4, 0.1], [0.3, 0.45, 0.15], [0.15, 0.3, 0.1]]), 0.03)
    dry = wear(rng, size, rng.uniform(0, 0.7))
    colour = lerp(green, jitter(rng, [0.6, 0.52, 0.3], 0.04), dry)
    albedo = colour * (0.25 + 0.9 * height)[..., None]
    words = ["dry"] if dry.mean() > 0.3 else ["lush"]
    return Surface(albedo, height, 0.7 + 0.2 * (1 - height), dielectric(rng, size), rng.uniform(6, 10), words, "grass")


def moss(rng, size):
    n = int(rng.integers(200, 600))
    f1, _, nearest = voronoi(rng.random((n, 2)), size)
    cushions = np.clip(1 - f1 / (0.8 * size / np.sqrt(n)), 0, 1) ** 0.4 * (0.6 + 0.4 * rng.random(n)[nearest])
    fuzz = fbm(rng, size, 64, 2)
    height = cushions * (0.7 + 0.3 * fuzz)
    green = jitter(rng, rng.choice([[0.25, 0.4, 0.1], [0.35, 0.42, 0.15], [0.18, 0.3, 0.12]]), 0.04)
    albedo = lerp(jitter(rng, [0.15, 0.12, 0.08], 0.02), green * (0.8 + 0.4 * fuzz)[..., None],
                  np.clip(cushions * 2, 0, 1))
    return Surface(albedo.astype(np.float32), height, 0.85 + 0.1 * fuzz, dielectric(rng, size), rng.uniform(5, 9),
                   ["soft"], "moss", 0.8)


def rock_face(rng, size):
    y, x = grid(size)
    crags = ridged(rng, size, 4, 6) ** 2
    layered = rng.random() < 0.5
    strata = 0.5 + 0.5 * np.sin(2 * np.pi * (int(rng.choice([4, 6, 10])) * y + 0.6 * fbm(rng, size, 2, 3))) if layered else 0
    height = np.clip(0.7 * crags + 0.3 * strata * crags + 0.1 * fbm(rng, size, 32, 2), 0, 1)
    base = jitter(rng, rng.choice([[0.5, 0.48, 0.45], [0.6, 0.45, 0.32], [0.65, 0.35, 0.25], [0.3, 0.3, 0.32],
                                   [0.75, 0.7, 0.6]]), 0.05)
    band = jitter(rng, base * rng.uniform(0.6, 1.3), 0.04)
    albedo = lerp(base, band, strata) * (0.6 + 0.5 * height)[..., None]
    return Surface(albedo.astype(np.float32), height, 0.9 - 0.2 * height, dielectric(rng, size), rng.uniform(10, 18),
                   ["layered"] if layered else ["rough"], "rock", 3.0)
