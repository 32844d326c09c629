"""Procedural material families. Each takes (rng, size) and returns a `Surface`.

Every pattern is built from wrap-around noise and cells, so every map tiles by construction.
Detail sits at the scales a 256 px texture shows (a few to tens of texels), not per texel.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .noise import blur, fbm, stretched_noise, value_noise, voronoi


@dataclass
class Surface:
    albedo: np.ndarray  # (H, W, 3) sRGB
    height: np.ndarray  # (H, W) in [0, 1]
    roughness: np.ndarray  # (H, W) linear
    specular: np.ndarray  # (H, W, 3) sRGB
    bump: float  # normal strength: height range in texels
    words: list[str] = field(default_factory=list)  # adjectives for the caption
    noun: str = ""


def _jitter(rng, rgb, amount=0.08):
    return np.clip(np.asarray(rgb, np.float32) + rng.normal(0, amount, 3).astype(np.float32), 0.02, 0.98)


def _lerp(a, b, t):
    """a..b by t; a (H, W) t blends colour images or constant colours channel-wise."""
    t = np.asarray(t, np.float32)
    if t.ndim == 2 and (np.ndim(a) == 3 or np.ndim(b) == 3 or np.ndim(a) == 1 or np.ndim(b) == 1):
        t = t[..., None]
    return a * (1 - t) + b * t


def _const(size, rgb):
    return np.broadcast_to(np.asarray(rgb, np.float32), (size, size, 3)).copy()


def _wear(rng, size, amount):
    """A worn-patch mask in [0, 1] (1 = worn)."""
    return np.clip((fbm(rng, size, 4, 4) - (1 - amount)) * 4, 0, 1)


def bricks(rng, size):
    rows = int(rng.choice([4, 6, 8, 8, 10]))
    cols = max(2, rows // 2)
    mortar = rng.uniform(0.004, 0.012)  # in texture units
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    row = np.floor(y * rows).astype(int)
    xs = (x + (row % 2) * 0.5 / cols) % 1.0
    col = np.floor(xs * cols).astype(int)
    fy, fx = y * rows - row, xs * cols - col
    edge = np.minimum(np.minimum(fy, 1 - fy) / rows, np.minimum(fx, 1 - fx) / cols)  # texture units
    in_mortar = edge < mortar
    wear = rng.uniform(0.0, 0.8)
    tints = rng.uniform(0.75, 1.15, (rows, cols)).astype(np.float32)[row % rows, col % cols]
    base = _jitter(rng, rng.choice([[0.55, 0.22, 0.15], [0.62, 0.35, 0.22], [0.45, 0.42, 0.4], [0.7, 0.55, 0.4]]))
    grain = fbm(rng, size, 8, 4)
    brick = base * (tints * (0.8 + 0.4 * grain))[..., None]
    mortar_rgb = _jitter(rng, [0.65, 0.62, 0.56], 0.05) * (0.85 + 0.3 * fbm(rng, size, 16, 3))[..., None]
    albedo = np.where(in_mortar[..., None], mortar_rgb, brick)
    chips = _wear(rng, size, wear) * (grain > 0.5)
    height = np.where(in_mortar, 0.1, blur(np.clip((edge - mortar) / (2 * mortar), 0, 1), 1) * 0.5 + 0.5 - 0.3 * chips)
    rough = np.where(in_mortar, 0.95, rng.uniform(0.6, 0.85) + 0.1 * grain)
    return Surface(albedo, height, rough, _const(size, [0.2, 0.2, 0.2]), rng.uniform(4, 10),
                   ["worn"] if wear > 0.5 else [], "bricks")


def square_tiles(rng, size):
    n = int(rng.choice([2, 4, 4, 8]))
    grout = rng.uniform(0.03, 0.07)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    fy, fx = (y * n) % 1, (x * n) % 1
    edge = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx))
    in_grout = edge < grout
    idx = (np.floor(y * n) * n + np.floor(x * n)).astype(int)
    base = _jitter(rng, rng.choice([[0.85, 0.85, 0.82], [0.2, 0.35, 0.55], [0.15, 0.15, 0.17], [0.6, 0.2, 0.15],
                                     [0.25, 0.45, 0.3]]), 0.1)
    two_tone = rng.random() < 0.4
    alt = _jitter(rng, 1 - base, 0.05)
    checker = ((np.floor(y * n) + np.floor(x * n)) % 2).astype(np.float32)
    tile = _lerp(base, alt, checker) if two_tone else base * (0.9 + 0.2 * rng.random(n * n)[idx])[..., None]
    tile = tile * (0.95 + 0.1 * fbm(rng, size, 8, 3))[..., None]
    albedo = np.where(in_grout[..., None], _jitter(rng, [0.5, 0.48, 0.45], 0.05), tile)
    gloss = rng.uniform(0.1, 0.35)
    height = np.where(in_grout, 0.0, blur(np.clip(edge / (grout * 2), 0, 1), 1) * 0.3 + 0.7)
    rough = np.where(in_grout, 0.9, gloss + 0.1 * fbm(rng, size, 32, 2))
    return Surface(albedo, height, rough, _const(size, [0.25, 0.25, 0.25]), rng.uniform(3, 6),
                   ["shiny"] if gloss < 0.2 else ["glazed"], "square tiles")


def hex_tiles(rng, size):
    cols = int(rng.choice([4, 6, 8]))
    rows = cols  # an even lattice that wraps (slightly squashed hexagons)
    pts = np.array([((i + 0.5 * (j % 2)) / cols, (j + 0.5) / rows) for j in range(rows) for i in range(cols)])
    f1, f2, nearest = voronoi(pts, size)
    gap = rng.uniform(1.5, 3.5) * size / 256
    in_grout = (f2 - f1) < gap
    base = _jitter(rng, rng.choice([[0.9, 0.88, 0.85], [0.1, 0.25, 0.35], [0.55, 0.3, 0.2], [0.3, 0.3, 0.32]]), 0.1)
    tile = base * (0.85 + 0.3 * rng.random(len(pts))[nearest])[..., None].astype(np.float32)
    albedo = np.where(in_grout[..., None], _jitter(rng, [0.35, 0.34, 0.33], 0.04), tile)
    height = np.clip((f2 - f1) / (gap * 3), 0, 1)
    rough = np.where(in_grout, 0.9, rng.uniform(0.15, 0.5))
    return Surface(albedo, height, rough, _const(size, [0.22, 0.22, 0.22]), rng.uniform(3, 6), [], "hexagonal tiles")


def wood_planks(rng, size):
    planks = int(rng.choice([3, 4, 5, 6, 8]))
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    row = np.floor(y * planks).astype(int)
    fy = y * planks - row
    offset = rng.random(planks)[row]
    warp = fbm(rng, size, 4, 3)
    rings = np.sin((fy * 6 + warp * 3 + offset * 10) * np.pi * rng.uniform(1.5, 3)) * 0.5 + 0.5
    grain = stretched_noise(rng, size, 4, 64)
    base = _jitter(rng, rng.choice([[0.55, 0.35, 0.18], [0.35, 0.2, 0.1], [0.75, 0.58, 0.38], [0.25, 0.16, 0.1]]), 0.06)
    dark = base * 0.6
    wood = _lerp(base, dark, np.clip(rings * 0.6 + grain * 0.4, 0, 1))
    wood = wood * (0.85 + 0.3 * rng.random(planks)[row])[..., None].astype(np.float32)
    # End joints: each plank row has a seam at its own offset.
    joint = np.abs(((x + offset) % 0.5) - 0.25) > 0.245
    gap = (np.minimum(fy, 1 - fy) < 0.03) | joint
    albedo = np.where(gap[..., None], wood * 0.35, wood)
    height = np.where(gap, 0.0, 0.8 + 0.2 * grain)
    varnish = rng.random() < 0.4
    rough = np.where(gap, 0.9, (0.3 if varnish else 0.7) + 0.15 * grain)
    return Surface(albedo, height, rough, _const(size, [0.18, 0.18, 0.18]), rng.uniform(3, 6),
                   ["polished"] if varnish else ["old"], "wooden planks")


def marble(rng, size):
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    turb = fbm(rng, size, 2, 6)
    k = int(rng.integers(1, 4))  # integer frequencies keep sin() periodic across the wrap
    veins = np.abs(np.sin((x * k + y * int(rng.integers(1, 3)) + turb * rng.uniform(2, 4)) * np.pi * 2))
    veins = veins ** rng.uniform(0.15, 0.4)
    base = _jitter(rng, rng.choice([[0.92, 0.9, 0.87], [0.15, 0.15, 0.16], [0.85, 0.8, 0.72], [0.3, 0.45, 0.35]]), 0.04)
    vein_rgb = _jitter(rng, base * 0.45 if base.mean() > 0.5 else np.minimum(base + 0.5, 1), 0.04)
    albedo = _lerp(vein_rgb, base, veins)
    rough = rng.uniform(0.05, 0.2) + 0.05 * turb
    return Surface(albedo, 0.5 + 0.02 * veins, rough, _const(size, [0.3, 0.3, 0.3]), 1.0, ["polished"], "marble")


def cobblestones(rng, size):
    n = int(rng.integers(12, 40))
    f1, f2, nearest = voronoi(rng.random((n, 2)), size)
    scale = size / np.sqrt(n)
    gap = rng.uniform(0.06, 0.14) * scale
    dome = np.clip(1 - f1 / (scale * 0.75), 0, 1) ** 0.5
    in_gap = (f2 - f1) < gap
    base = _jitter(rng, rng.choice([[0.5, 0.48, 0.45], [0.45, 0.38, 0.3], [0.35, 0.36, 0.4]]), 0.05)
    stone = base * (0.75 + 0.5 * rng.random(n)[nearest])[..., None].astype(np.float32)
    stone = stone * (0.85 + 0.3 * fbm(rng, size, 16, 3))[..., None]
    albedo = np.where(in_gap[..., None], _jitter(rng, [0.25, 0.22, 0.18], 0.04), stone)
    height = np.where(in_gap, 0.0, 0.3 + 0.7 * dome) * (0.9 + 0.1 * fbm(rng, size, 32, 2))
    return Surface(albedo, height, np.where(in_gap, 0.95, rng.uniform(0.5, 0.8)), _const(size, [0.2] * 3),
                   rng.uniform(6, 12), ["rough"], "stone cobbles")


def metal_plates(rng, size):
    n = int(rng.choice([1, 2, 2, 4]))
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    fy, fx = (y * n) % 1, (x * n) % 1
    seam = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx)) < 0.008 * n
    rivet_d = np.hypot(np.minimum(fy, 1 - fy) - 0.05, np.minimum(fx, 1 - fx) - 0.05) * size / n
    rivets = np.clip(1 - rivet_d / (size / n * 0.02 + 1.5), 0, 1)
    brushed = stretched_noise(rng, size, 8, 128) * 0.6 + stretched_noise(rng, size, 4, 64) * 0.4
    metal = _jitter(rng, rng.choice([[0.75, 0.75, 0.77], [0.8, 0.6, 0.4], [0.55, 0.56, 0.6]]), 0.04)
    rust_amount = rng.uniform(0, 0.9)
    rust = _wear(rng, size, rust_amount) * (0.6 + 0.4 * fbm(rng, size, 16, 3))
    rust_rgb = _jitter(rng, [0.45, 0.2, 0.08], 0.05) * (0.7 + 0.5 * fbm(rng, size, 32, 2))[..., None]
    albedo = _lerp(metal * 0.05, rust_rgb, rust)  # metals have (almost) no diffuse
    specular = _lerp(metal * (0.9 + 0.1 * brushed[..., None]), np.full(3, 0.15, np.float32), rust)
    height = 0.5 + 0.5 * rivets - 0.4 * seam + 0.05 * brushed + 0.1 * rust
    rough = (rng.uniform(0.15, 0.35) + 0.1 * brushed) * (1 - rust) + 0.85 * rust
    words = ["rusty"] if rust_amount > 0.5 else ["brushed", "shiny"]
    return Surface(albedo, height, rough, specular, rng.uniform(2, 5), words, "metal plates")


def woven_fabric(rng, size):
    threads = int(rng.choice([8, 12, 16, 16, 24]))  # threads of 10+ texels: weave a 256 px map can show
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    u, v = x * threads, y * threads
    over = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    warp = np.sin((u % 1) * np.pi)
    weft = np.sin((v % 1) * np.pi)
    height = np.where(over > 0, warp * (0.6 + 0.4 * weft), weft * (0.6 + 0.4 * warp))
    c1 = _jitter(rng, rng.random(3) * 0.8 + 0.1, 0.02)
    c2 = _jitter(rng, c1 * rng.uniform(0.6, 1.0), 0.05)
    albedo = _lerp(c1, c2, over) * (0.75 + 0.25 * height)[..., None] * (0.9 + 0.2 * fbm(rng, size, 8, 2))[..., None]
    return Surface(albedo, height, 0.85 + 0.1 * fbm(rng, size, 16, 2), _const(size, [0.08] * 3), rng.uniform(2, 4),
                   ["soft"], "woven fabric")


def leather(rng, size):
    n = int(rng.integers(150, 400))
    f1, f2, _ = voronoi(rng.random((n, 2)), size)
    creases = np.clip((f2 - f1) / 3.0, 0, 1)
    fine = fbm(rng, size, 32, 3)
    base = _jitter(rng, rng.choice([[0.35, 0.2, 0.12], [0.1, 0.08, 0.07], [0.55, 0.38, 0.22], [0.4, 0.1, 0.1]]), 0.05)
    albedo = base * (0.7 + 0.3 * creases)[..., None] * (0.9 + 0.2 * fine)[..., None]
    gloss = rng.uniform(0.3, 0.6)
    return Surface(albedo, 0.6 * creases + 0.4 * fine, gloss + 0.2 * (1 - creases), _const(size, [0.15] * 3),
                   rng.uniform(2, 4), ["smooth"] if gloss < 0.4 else [], "leather")


def soil_gravel(rng, size):
    ground = fbm(rng, size, 4, 6)
    n = int(rng.integers(80, 250))
    f1, _, nearest = voronoi(rng.random((n, 2)), size)
    radius = rng.uniform(0.25, 0.45) * size / np.sqrt(n)
    pebble = np.clip(1 - f1 / radius, 0, 1) ** 0.6 * (rng.random(n)[nearest] < rng.uniform(0.3, 0.9))
    soil = _jitter(rng, rng.choice([[0.35, 0.25, 0.17], [0.5, 0.4, 0.3], [0.25, 0.2, 0.15]]), 0.04)
    stones = _jitter(rng, [0.55, 0.53, 0.5], 0.06) * (0.7 + 0.5 * rng.random(n)[nearest])[..., None].astype(np.float32)
    albedo = _lerp(soil * (0.7 + 0.5 * ground)[..., None], stones, (pebble > 0.05).astype(np.float32))
    height = 0.4 * ground + 0.6 * pebble
    return Surface(albedo, height, 0.85 + 0.1 * ground - 0.2 * pebble, _const(size, [0.12] * 3),
                   rng.uniform(6, 12), ["rough"], "soil and gravel")


def plaster_concrete(rng, size):
    base_noise = fbm(rng, size, 4, 6)
    pores = (fbm(rng, size, 32, 2) > rng.uniform(0.72, 0.8)).astype(np.float32)
    n = int(rng.integers(4, 10))
    f1, f2, _ = voronoi(rng.random((n, 2)), size)
    cracked = rng.random() < 0.5
    crack = ((f2 - f1) < 1.2).astype(np.float32) * (fbm(rng, size, 8, 2) > 0.5) if cracked else 0 * f1
    base = _jitter(rng, rng.choice([[0.7, 0.69, 0.66], [0.55, 0.55, 0.55], [0.85, 0.8, 0.7]]), 0.04)
    albedo = base * (0.85 + 0.25 * base_noise)[..., None] * (1 - 0.4 * np.maximum(pores, crack))[..., None]
    height = 0.5 + 0.3 * base_noise - 0.4 * pores - 0.5 * crack
    words = ["cracked"] if cracked else ["smooth"]
    noun = "concrete" if base.mean() < 0.62 else "plaster"
    return Surface(albedo, height, 0.8 + 0.15 * base_noise, _const(size, [0.12] * 3), rng.uniform(2, 5), words, noun)


FAMILIES = {
    "bricks": bricks, "square_tiles": square_tiles, "hex_tiles": hex_tiles, "wood_planks": wood_planks,
    "marble": marble, "cobblestones": cobblestones, "metal_plates": metal_plates, "woven_fabric": woven_fabric,
    "leather": leather, "soil_gravel": soil_gravel, "plaster_concrete": plaster_concrete,
}
