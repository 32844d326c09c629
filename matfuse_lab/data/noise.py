"""Seamless (wrap-around) noise and cell patterns for procedural materials. All (H, W) float32."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable value noise in [0, 1]: a random `cells` x `cells` lattice, smoothly interpolated with wrap."""
    grid = rng.random((cells, cells), dtype=np.float32)
    t = np.arange(size, dtype=np.float32) * cells / size
    i0 = np.floor(t).astype(np.int64)
    f = t - i0
    f = f * f * (3 - 2 * f)  # smoothstep
    i0, i1 = i0 % cells, (i0 + 1) % cells
    rows = grid[i0] * (1 - f)[:, None] + grid[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None] + rows[:, i1] * f[None]


def fbm(rng: np.random.Generator, size: int, cells: int = 4, octaves: int = 5, persistence: float = 0.5) -> np.ndarray:
    """Fractal sum of value noise, normalised to [0, 1]; `cells` doubles each octave (stays tileable)."""
    total, amp, norm = np.zeros((size, size), np.float32), 1.0, 0.0
    cells = min(cells, size)  # at least one octave on a texture smaller than the lattice
    for _ in range(octaves):
        if cells > size:
            break
        total += amp * value_noise(rng, size, cells)
        norm += amp
        amp *= persistence
        cells *= 2
    return total / norm


def stretched_noise(rng: np.random.Generator, size: int, cells_x: int, cells_y: int) -> np.ndarray:
    """Anisotropic tileable noise (long streaks along x), e.g. brushed metal or wood grain."""
    grid = rng.random((cells_y, cells_x), dtype=np.float32)
    ty = np.arange(size, dtype=np.float32) * cells_y / size
    tx = np.arange(size, dtype=np.float32) * cells_x / size
    y0, x0 = np.floor(ty).astype(np.int64), np.floor(tx).astype(np.int64)
    fy, fx = ty - y0, tx - x0
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
    rows = grid[y0 % cells_y] * (1 - fy)[:, None] + grid[(y0 + 1) % cells_y] * fy[:, None]
    return rows[:, x0 % cells_x] * (1 - fx)[None] + rows[:, (x0 + 1) % cells_x] * fx[None]


def voronoi(points: np.ndarray, size: int):
    """Toroidal Voronoi of `points` (N >= 2, 2) in [0, 1)^2 -> (F1, F2 distances in texels, nearest index)."""
    tree = cKDTree(np.mod(points, 1.0) * size, boxsize=size)  # boxsize: distances wrap around
    coords = np.arange(size, dtype=np.float64) + 0.5
    gy, gx = np.meshgrid(coords, coords, indexing="ij")
    dist, index = tree.query(np.stack([gx.ravel(), gy.ravel()], axis=1), k=2)
    f1, f2 = (dist[:, i].reshape(size, size).astype(np.float32) for i in (0, 1))
    return f1, f2, index[:, 0].reshape(size, size)


def height_to_normal(height: np.ndarray, strength: float) -> np.ndarray:
    """OpenGL tangent-space normals (encoded n*0.5+0.5) from a height field by wrap-around central differences.

    `strength` is the height range in texels' units across the texture (larger: bumpier).
    """
    dx = (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)) * 0.5 * strength
    dy = (np.roll(height, 1, axis=0) - np.roll(height, -1, axis=0)) * 0.5 * strength  # rows go down, +Y up
    n = np.stack([-dx, -dy, np.ones_like(height)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return (n * 0.5 + 0.5).astype(np.float32)


def blur(img: np.ndarray, radius: int) -> np.ndarray:
    """Wrap-around box blur (two passes), for soft bevels."""
    out = img.astype(np.float32)
    for _ in range(2):
        for axis in (0, 1):
            acc = np.zeros_like(out)
            for k in range(-radius, radius + 1):
                acc += np.roll(out, k, axis=axis)
            out = acc / (2 * radius + 1)
    return out
