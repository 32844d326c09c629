"""Textiles and hides: woven fabric, leather, carpet, velvet."""

from __future__ import annotations

import numpy as np

from ..noise import fbm, stretched_noise, voronoi
from .surface import Surface, dielectric, grid, jitter, lerp


def woven_fabric(rng, size):
    threads = int(rng.choice([8, 12, 16, 16, 24]))  # threads of 10+ texels: weave a 256 px map can show
    y, x = grid(size)
    u, v = x * threads, y * threads
    over = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    warp = np.sin((u % 1) * np.pi)
    weft = np.sin((v % 1) * np.pi)
    height = np.where(over > 0, warp * (0.6 + 0.4 * weft), weft * (0.6 + 0.4 * warp))
    c1 = jitter(rng, rng.random(3) * 0.8 + 0.1, 0.02)
    c2 = jitter(rng, c1 * rng.uniform(0.6, 1.0), 0.05)
    albedo = lerp(c1, c2, over) * (0.75 + 0.25 * height)[..., None] * (0.9 + 0.2 * fbm(rng, size, 8, 2))[..., None]
    return Surface(albedo, height, 0.85 + 0.1 * fbm(rng, size, 16, 2), dielectric(rng, size), rng.uniform(2, 4),
                   ["soft"], "woven fabric")




def leather(rng, size):
    n = int(rng.integers(150, 400))
    f1, f2, _ = voronoi(rng.random((n, 2)), size)
    creases = np.clip((f2 - f1) / 3.0, 0, 1)
    fine = fbm(rng, size, 32, 3)
    base = jitter(rng, rng.choice([[0.35, 0.2, 0.12], [0.1, 0.08, 0.07], [0.55, 0.38, 0.22], [0.4, 0.1, 0.1]]), 0.05)
    albedo = base * (0.7 + 0.3 * creases)[..., None] * (0.9 + 0.2 * fine)[..., None]
    gloss = rng.uniform(0.3, 0.6)
    return Surface(albedo, 0.6 * creases + 0.4 * fine, gloss + 0.2 * (1 - creases), dielectric(rng, size),
                   rng.uniform(2, 4), ["smooth"] if gloss < 0.4 else [], "leather")




def carpet(rng, size):
    tufts = int(rng.integers(1500, 3500))
    f1, _, nearest = voronoi(rng.random((tufts, 2)), size)
    pile = np.clip(1 - f1 / (0.7 * size / np.sqrt(tufts)), 0, 1) ** 0.5 * (0.7 + 0.3 * rng.random(tufts)[nearest])
    c1 = jitter(rng, rng.random(3) * 0.8 + 0.1, 0.02)
    pattern = rng.random() < 0.4
    if pattern:  # broad stripes or blotches of a second colour
        y, x = grid(size)
        stripes = (np.sin(2 * np.pi * int(rng.choice([2, 3, 4])) * y) > 0).astype(np.float32)
        mix = stripes if rng.random() < 0.5 else (fbm(rng, size, 4, 3) > 0.5).astype(np.float32)
        colour = lerp(c1, jitter(rng, rng.random(3) * 0.8 + 0.1, 0.02), mix)
    else:
        colour = c1 * (0.9 + 0.2 * fbm(rng, size, 8, 2))[..., None]
    albedo = colour * (0.6 + 0.4 * pile)[..., None]
    height = pile * (0.8 + 0.2 * fbm(rng, size, 32, 2))
    return Surface(albedo.astype(np.float32), height, 0.95 - 0.05 * pile, dielectric(rng, size), rng.uniform(2, 4),
                   ["patterned"] if pattern else ["soft"], "carpet", 0.3)


def velvet(rng, size):
    base = jitter(rng, rng.choice([[0.45, 0.05, 0.08], [0.08, 0.3, 0.15], [0.1, 0.12, 0.4], [0.3, 0.08, 0.35],
                                   [0.1, 0.1, 0.1]]), 0.04)
    crushed = rng.random() < 0.5
    nap = fbm(rng, size, 4, 5) if crushed else stretched_noise(rng, size, 2, 16)  # where the pile lies flat
    sheen = 0.7 + 0.6 * nap
    albedo = np.clip(base * sheen[..., None], 0, 1)
    fibres = fbm(rng, size, 64, 2)
    return Surface(albedo, 0.5 + 0.2 * nap + 0.1 * fibres, 0.75 + 0.15 * nap, dielectric(rng, size), 1.5,
                   ["crushed"] if crushed else ["soft"], "velvet", 0.2)
