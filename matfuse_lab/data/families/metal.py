"""Metals: plates, corrugated sheet, painted and rusted metal. Bare metal has (almost) no diffuse
and reflects its colour; paint and rust are dielectrics."""

from __future__ import annotations

import numpy as np

from ..noise import fbm, stretched_noise, voronoi
from .surface import DIELECTRIC_SPECULAR, Surface, grid, jitter, lerp, metal_colour, random_metal, wear


def metal_plates(rng, size):
    n = int(rng.choice([1, 2, 2, 4]))
    y, x = grid(size)
    fy, fx = (y * n) % 1, (x * n) % 1
    seam = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx)) < 0.008 * n
    rivet_d = np.hypot(np.minimum(fy, 1 - fy) - 0.05, np.minimum(fx, 1 - fx) - 0.05) * size / n
    rivets = np.clip(1 - rivet_d / (size / n * 0.02 + 1.5), 0, 1)
    brushed = stretched_noise(rng, size, 8, 128) * 0.6 + stretched_noise(rng, size, 4, 64) * 0.4
    name = random_metal(rng)
    metal = metal_colour(rng, name)
    rust_amount = rng.uniform(0, 0.9)
    rust = wear(rng, size, rust_amount) * (0.6 + 0.4 * fbm(rng, size, 16, 3))
    rust_rgb = jitter(rng, [0.45, 0.2, 0.08], 0.05) * (0.7 + 0.5 * fbm(rng, size, 32, 2))[..., None]
    albedo = lerp(metal * 0.05, rust_rgb, rust)  # metals have (almost) no diffuse
    specular = lerp(metal * (0.9 + 0.1 * brushed[..., None]), np.full(3, DIELECTRIC_SPECULAR, np.float32), rust)
    height = 0.5 + 0.5 * rivets - 0.4 * seam + 0.05 * brushed + 0.1 * rust
    rough = (rng.uniform(0.15, 0.35) + 0.1 * brushed) * (1 - rust) + 0.85 * rust
    words = ["rusty"] if rust_amount > 0.5 else ["brushed", "shiny"]
    return Surface(albedo, height, rough, specular, rng.uniform(2, 5), words, "metal plates", metal=name)


def corrugated_metal(rng, size):
    waves = int(rng.choice([6, 8, 12, 16]))
    y, x = grid(size)
    profile = 0.5 + 0.5 * np.sin(2 * np.pi * waves * x)
    painted = rng.random() < 0.5
    name = random_metal(rng)
    metal = metal_colour(rng, name)
    rust = wear(rng, size, rng.uniform(0, 0.8)) * (0.5 + 0.5 * fbm(rng, size, 16, 3))
    streaks = stretched_noise(rng, size, 24, 3).T  # rust runs down the sheet
    rust = np.clip(rust + 0.5 * rust * streaks, 0, 1)
    rust_rgb = jitter(rng, [0.42, 0.2, 0.08], 0.05) * (0.7 + 0.5 * fbm(rng, size, 32, 2))[..., None]
    if painted:
        paint = jitter(rng, rng.random(3) * 0.8 + 0.1, 0.03) * (0.9 + 0.1 * profile)[..., None]
        albedo, specular = lerp(paint, rust_rgb, rust), np.full((size, size, 3), DIELECTRIC_SPECULAR, np.float32)
        rough = 0.45 + 0.4 * rust
    else:
        crystals = int(rng.integers(80, 200))  # zinc spangle: cells of slightly different sheen
        spangle = rng.random(crystals)[voronoi(rng.random((crystals, 2)), size)[2]].astype(np.float32)
        albedo = lerp(metal * 0.04, rust_rgb, rust)
        specular = lerp(metal * (0.9 + 0.1 * spangle[..., None]), np.full(3, DIELECTRIC_SPECULAR, np.float32), rust)
        rough = (0.25 + 0.15 * spangle) * (1 - rust) + 0.85 * rust
    words = ["rusty"] if rust.mean() > 0.15 else (["painted"] if painted else ["galvanized"])
    return Surface(albedo.astype(np.float32), profile + 0.05 * rust, rough, specular.astype(np.float32),
                   rng.uniform(6, 12), words, "corrugated metal", 0.3, metal="" if painted else name)


def painted_metal(rng, size):
    paint = jitter(rng, rng.random(3) * 0.85 + 0.05, 0.03)
    name = random_metal(rng)
    metal = metal_colour(rng, name)
    peel = fbm(rng, size, 32, 3)
    chipped = wear(rng, size, rng.uniform(0.1, 0.7)) * (peel > 0.5)
    bare = (chipped > 0.3).astype(np.float32)
    orange_peel = fbm(rng, size, 32, 2)
    albedo = lerp(paint * (0.95 + 0.1 * orange_peel)[..., None], metal * 0.04, bare)
    specular = lerp(np.full(3, DIELECTRIC_SPECULAR, np.float32), metal, bare)
    height = 0.7 - 0.3 * bare + 0.03 * orange_peel
    gloss = rng.uniform(0.15, 0.5)
    rough = lerp(gloss + 0.1 * orange_peel, 0.35 + 0.2 * peel, bare)
    return Surface(albedo.astype(np.float32), height, rough, specular.astype(np.float32), rng.uniform(1, 3),
                   ["chipped"] if bare.mean() > 0.05 else ["glossy" if gloss < 0.3 else "satin"], "painted metal", 0.2,
                   metal=name)


def rusted_metal(rng, size):
    name = random_metal(rng)
    metal = metal_colour(rng, name)
    n = int(rng.integers(200, 600))
    f1, _, nearest = voronoi(rng.random((n, 2)), size)
    pit = np.clip(1 - f1 / (rng.uniform(1.5, 4) * size / 256), 0, 1) * (rng.random(n)[nearest] < 0.5)
    rust = np.clip(wear(rng, size, rng.uniform(0.6, 1.0)) + 0.5 * pit, 0, 1)
    flakes = fbm(rng, size, 16, 4)
    rust_rgb = lerp(jitter(rng, [0.45, 0.22, 0.08], 0.05), jitter(rng, [0.25, 0.12, 0.06], 0.03), flakes)
    albedo = lerp(metal * 0.04, rust_rgb, rust)
    specular = lerp(metal, np.full(3, DIELECTRIC_SPECULAR, np.float32), rust)
    height = 0.5 + 0.3 * flakes * rust - 0.4 * pit
    rough = 0.3 * (1 - rust) + (0.8 + 0.15 * flakes) * rust
    return Surface(albedo.astype(np.float32), height, rough, specular.astype(np.float32), rng.uniform(3, 6),
                   ["pitted" if pit.mean() > 0.03 else "flaking"], "rusted metal", metal=name)
