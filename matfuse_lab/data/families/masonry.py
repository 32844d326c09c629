"""Masonry, stone and ceramics: bricks, tiles, cobbles, plaster, marble, terrazzo, asphalt, roofs."""

from __future__ import annotations

import numpy as np

from ..noise import blur, fbm, voronoi
from .surface import Surface, dielectric, grid, jitter, lerp, wear


def bricks(rng, size):
    rows = int(rng.choice([4, 6, 8, 8, 10]))
    cols = max(2, rows // 2)
    mortar = rng.uniform(0.004, 0.012)  # in texture units
    y, x = grid(size)
    row = np.floor(y * rows).astype(int)
    xs = (x + (row % 2) * 0.5 / cols) % 1.0
    col = np.floor(xs * cols).astype(int)
    fy, fx = y * rows - row, xs * cols - col
    edge = np.minimum(np.minimum(fy, 1 - fy) / rows, np.minimum(fx, 1 - fx) / cols)  # texture units
    in_mortar = edge < mortar
    worn = rng.uniform(0.0, 0.8)
    tints = rng.uniform(0.75, 1.15, (rows, cols)).astype(np.float32)[row % rows, col % cols]
    base = jitter(rng, rng.choice([[0.55, 0.22, 0.15], [0.62, 0.35, 0.22], [0.45, 0.42, 0.4], [0.7, 0.55, 0.4]]))
    grain = fbm(rng, size, 8, 4)
    brick = base * (tints * (0.8 + 0.4 * grain))[..., None]
    mortar_rgb = jitter(rng, [0.65, 0.62, 0.56], 0.05) * (0.85 + 0.3 * fbm(rng, size, 16, 3))[..., None]
    albedo = np.where(in_mortar[..., None], mortar_rgb, brick)
    chips = wear(rng, size, worn) * (grain > 0.5)
    height = np.where(in_mortar, 0.1, blur(np.clip((edge - mortar) / (2 * mortar), 0, 1), 1) * 0.5 + 0.5 - 0.3 * chips)
    rough = np.where(in_mortar, 0.95, rng.uniform(0.6, 0.85) + 0.1 * grain)
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(4, 10),
                   ["worn"] if worn > 0.5 else [], "bricks")




def square_tiles(rng, size):
    n = int(rng.choice([2, 4, 4, 8]))
    grout = rng.uniform(0.03, 0.07)
    y, x = grid(size)
    fy, fx = (y * n) % 1, (x * n) % 1
    edge = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx))
    in_grout = edge < grout
    idx = (np.floor(y * n) * n + np.floor(x * n)).astype(int)
    base = jitter(rng, rng.choice([[0.85, 0.85, 0.82], [0.2, 0.35, 0.55], [0.15, 0.15, 0.17], [0.6, 0.2, 0.15],
                                     [0.25, 0.45, 0.3]]), 0.1)
    two_tone = rng.random() < 0.4
    alt = jitter(rng, 1 - base, 0.05)
    checker = ((np.floor(y * n) + np.floor(x * n)) % 2).astype(np.float32)
    tile = lerp(base, alt, checker) if two_tone else base * (0.9 + 0.2 * rng.random(n * n)[idx])[..., None]
    tile = tile * (0.95 + 0.1 * fbm(rng, size, 8, 3))[..., None]
    albedo = np.where(in_grout[..., None], jitter(rng, [0.5, 0.48, 0.45], 0.05), tile)
    gloss = rng.uniform(0.1, 0.35)
    height = np.where(in_grout, 0.0, blur(np.clip(edge / (grout * 2), 0, 1), 1) * 0.3 + 0.7)
    rough = np.where(in_grout, 0.9, gloss + 0.1 * fbm(rng, size, 32, 2))
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(3, 6),
                   ["shiny"] if gloss < 0.2 else ["glazed"], "square tiles")




def hex_tiles(rng, size):
    cols = int(rng.choice([4, 6, 8]))
    rows = cols  # an even lattice that wraps (slightly squashed hexagons)
    pts = np.array([((i + 0.5 * (j % 2)) / cols, (j + 0.5) / rows) for j in range(rows) for i in range(cols)])
    f1, f2, nearest = voronoi(pts, size)
    gap = rng.uniform(1.5, 3.5) * size / 256
    in_grout = (f2 - f1) < gap
    base = jitter(rng, rng.choice([[0.9, 0.88, 0.85], [0.1, 0.25, 0.35], [0.55, 0.3, 0.2], [0.3, 0.3, 0.32]]), 0.1)
    tile = base * (0.85 + 0.3 * rng.random(len(pts))[nearest])[..., None].astype(np.float32)
    albedo = np.where(in_grout[..., None], jitter(rng, [0.35, 0.34, 0.33], 0.04), tile)
    height = np.clip((f2 - f1) / (gap * 3), 0, 1)
    rough = np.where(in_grout, 0.9, rng.uniform(0.15, 0.5))
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(3, 6), [], "hexagonal tiles")




def cobblestones(rng, size):
    n = int(rng.integers(12, 40))
    f1, f2, nearest = voronoi(rng.random((n, 2)), size)
    scale = size / np.sqrt(n)
    gap = rng.uniform(0.06, 0.14) * scale
    dome = np.clip(1 - f1 / (scale * 0.75), 0, 1) ** 0.5
    in_gap = (f2 - f1) < gap
    base = jitter(rng, rng.choice([[0.5, 0.48, 0.45], [0.45, 0.38, 0.3], [0.35, 0.36, 0.4]]), 0.05)
    stone = base * (0.75 + 0.5 * rng.random(n)[nearest])[..., None].astype(np.float32)
    stone = stone * (0.85 + 0.3 * fbm(rng, size, 16, 3))[..., None]
    albedo = np.where(in_gap[..., None], jitter(rng, [0.25, 0.22, 0.18], 0.04), stone)
    height = np.where(in_gap, 0.0, 0.3 + 0.7 * dome) * (0.9 + 0.1 * fbm(rng, size, 32, 2))
    return Surface(albedo, height, np.where(in_gap, 0.95, rng.uniform(0.5, 0.8)), dielectric(rng, size),
                   rng.uniform(6, 12), ["rough"], "stone cobbles")




def plaster_concrete(rng, size):
    base_noise = fbm(rng, size, 4, 6)
    pores = (fbm(rng, size, 32, 2) > rng.uniform(0.72, 0.8)).astype(np.float32)
    n = int(rng.integers(4, 10))
    f1, f2, _ = voronoi(rng.random((n, 2)), size)
    cracked = rng.random() < 0.5
    crack = ((f2 - f1) < 1.2).astype(np.float32) * (fbm(rng, size, 8, 2) > 0.5) if cracked else 0 * f1
    base = jitter(rng, rng.choice([[0.7, 0.69, 0.66], [0.55, 0.55, 0.55], [0.85, 0.8, 0.7]]), 0.04)
    albedo = base * (0.85 + 0.25 * base_noise)[..., None] * (1 - 0.4 * np.maximum(pores, crack))[..., None]
    height = 0.5 + 0.3 * base_noise - 0.4 * pores - 0.5 * crack
    words = ["cracked"] if cracked else ["smooth"]
    noun = "concrete" if base.mean() < 0.62 else "plaster"
    return Surface(albedo, height, 0.8 + 0.15 * base_noise, dielectric(rng, size), rng.uniform(2, 5), words, noun)


def marble(rng, size):
    y, x = grid(size)
    turb = fbm(rng, size, 2, 6)
    k = int(rng.integers(1, 4))  # integer frequencies keep sin() periodic across the wrap
    veins = np.abs(np.sin((x * k + y * int(rng.integers(1, 3)) + turb * rng.uniform(2, 4)) * np.pi * 2))
    veins = veins ** rng.uniform(0.15, 0.4)
    base = jitter(rng, rng.choice([[0.92, 0.9, 0.87], [0.15, 0.15, 0.16], [0.85, 0.8, 0.72], [0.3, 0.45, 0.35]]), 0.04)
    vein_rgb = jitter(rng, base * 0.45 if base.mean() > 0.5 else np.minimum(base + 0.5, 1), 0.04)
    albedo = lerp(vein_rgb, base, veins)
    rough = rng.uniform(0.05, 0.2) + 0.05 * turb
    return Surface(albedo, 0.5 + 0.02 * veins, rough, dielectric(rng, size), 1.0, ["polished"], "marble")




def roof_tiles(rng, size):
    rows = int(rng.choice([4, 6, 8]))
    cols = int(rng.choice([4, 6, 8]))
    y, x = grid(size)
    row = np.floor(y * rows).astype(int)
    xs = (x + (row % 2) * 0.5 / cols) % 1.0
    col = np.floor(xs * cols).astype(int)
    fy, fx = y * rows - row, xs * cols - col  # fy grows down the tile, towards its lip
    scalloped = rng.random() < 0.5
    if scalloped:  # a rounded lip: below the arc lies the top of the next row's tile
        under = (fy > 0.5) & (np.hypot(fx - 0.5, (fy - 0.5) * 2) > 0.5)
    else:
        under = np.minimum(fx, 1 - fx) < rng.uniform(0.02, 0.05)
    base = jitter(rng, rng.choice([[0.6, 0.28, 0.16], [0.5, 0.22, 0.14], [0.28, 0.29, 0.32], [0.4, 0.36, 0.3]]), 0.05)
    tint = rng.uniform(0.8, 1.15, (rows, cols)).astype(np.float32)[row % rows, col % cols]
    grain = fbm(rng, size, 16, 3)
    tile = base * (tint * (0.85 + 0.3 * grain))[..., None] * (0.75 + 0.25 * fy)[..., None]
    albedo = np.where(under[..., None], base * 0.25, tile)
    moss = wear(rng, size, rng.uniform(0, 0.5)) * (grain > 0.45)
    albedo = lerp(albedo, jitter(rng, [0.3, 0.38, 0.15], 0.04), moss * (1 - under))
    height = np.where(under, 0.05 + 0.2 * fy, 0.3 + 0.6 * fy + 0.1 * grain)
    rough = np.where(under, 0.95, rng.uniform(0.55, 0.8) + 0.15 * grain + 0.2 * moss)
    words = ["mossy"] if moss.mean() > 0.05 else (["scalloped"] if scalloped else [])
    return Surface(albedo, height, rough, dielectric(rng, size), rng.uniform(6, 10), words, "roof tiles")


def terrazzo(rng, size):
    n = int(rng.integers(300, 900))
    f1, f2, nearest = voronoi(rng.random((n, 2)), size)
    chip = ((f2 - f1) > rng.uniform(2, 5) * size / 256) & (rng.random(n)[nearest] < rng.uniform(0.3, 0.6))
    matrix = jitter(rng, rng.choice([[0.88, 0.86, 0.82], [0.6, 0.6, 0.6], [0.25, 0.25, 0.27], [0.85, 0.75, 0.7]]), 0.04)
    colours = np.stack([jitter(rng, rng.random(3) * 0.9 + 0.05, 0.05) for _ in range(4)])
    chips = colours[rng.integers(0, 4, n)][nearest] * (0.85 + 0.3 * rng.random(n)[nearest])[..., None]
    albedo = np.where(chip[..., None], chips, matrix * (0.95 + 0.1 * fbm(rng, size, 16, 3))[..., None])
    height = 0.5 + 0.02 * chip + 0.02 * fbm(rng, size, 32, 2)
    rough = np.where(chip, rng.uniform(0.05, 0.2), rng.uniform(0.15, 0.35))
    return Surface(albedo.astype(np.float32), height, rough, dielectric(rng, size), 1.0, ["polished"], "terrazzo", 0.2)


def glazed_ceramic(rng, size):
    n = int(rng.integers(60, 220))
    f1, f2, _ = voronoi(rng.random((n, 2)), size)
    crackle = np.clip(1 - (f2 - f1) / (1.2 * size / 256), 0, 1) * (rng.random() < 0.7)
    base = jitter(rng, rng.choice([[0.9, 0.88, 0.8], [0.2, 0.4, 0.5], [0.55, 0.65, 0.5], [0.7, 0.3, 0.2],
                                   [0.15, 0.2, 0.35]]), 0.08)
    pooling = fbm(rng, size, 4, 4)  # glaze pools thicker (darker) in places
    albedo = base * (0.85 + 0.25 * pooling)[..., None] * (1 - 0.5 * crackle)[..., None]
    height = 0.5 + 0.1 * pooling - 0.2 * crackle
    rough = rng.uniform(0.03, 0.15) + 0.05 * pooling + 0.3 * crackle
    words = ["crackled"] if crackle.max() > 0 else ["glossy"]
    return Surface(albedo, height, rough, dielectric(rng, size), 2.0, words, "glazed ceramic", 0.15)


def asphalt(rng, size):
    n = int(rng.integers(1500, 4000))
    f1, _, nearest = voronoi(rng.random((n, 2)), size)
    radius = rng.uniform(0.3, 0.5) * size / np.sqrt(n)
    stone = np.clip(1 - f1 / radius, 0, 1) ** 0.7 * (rng.random(n)[nearest] < rng.uniform(0.3, 0.7))
    binder = jitter(rng, rng.choice([[0.12, 0.12, 0.13], [0.2, 0.2, 0.2], [0.3, 0.29, 0.28]]), 0.02)
    stones = jitter(rng, [0.5, 0.48, 0.45], 0.06) * (0.6 + 0.6 * rng.random(n)[nearest])[..., None].astype(np.float32)
    stains = fbm(rng, size, 4, 5)
    albedo = lerp(binder * (0.8 + 0.4 * stains)[..., None], stones, np.clip(stone * 3, 0, 1))
    cracked = rng.random() < 0.4
    cracks = np.zeros_like(f1)
    if cracked:
        g1, g2, _ = voronoi(rng.random((int(rng.integers(3, 8)), 2)), size)
        cracks = ((g2 - g1) < 1.5 * size / 256) * (fbm(rng, size, 8, 2) > 0.45)
        albedo = albedo * (1 - 0.6 * cracks)[..., None]
    height = 0.4 + 0.5 * stone + 0.1 * stains - 0.4 * cracks
    rough = 0.85 + 0.1 * stains - 0.15 * stone
    return Surface(albedo.astype(np.float32), height, rough, dielectric(rng, size), rng.uniform(4, 8),
                   ["cracked"] if cracked else ["rough"], "asphalt")
