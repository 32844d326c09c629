"""Diffusion over overlapping latent windows (MultiDiffusion: Bar-Tal, Yariv, Lipman & Dekel 2023,
"MultiDiffusion: Fusing Diffusion Paths for Controlled Image Generation").

The UNet sees windows of at most `size` latent pixels (the model's native tile by default), so its
memory and its attention stay those of one window whatever the map's size. Where windows overlap
their outputs are blended, with weights that ramp down towards each window's edges: MultiDiffusion's
least-squares fusion, which every sampler here can take since each step is linear in the UNet's
output. With `wrap` (tileable requests) windows run across the edges and the result tiles, and the
window grid moves by a fraction of a stride at every call (as noise rolling in TileGen and ControlMat
moves it), so no pixel line is a window edge at every step.
"""

from __future__ import annotations

import math
from typing import Callable

import torch


class WindowedUNet:
    """A function like `model.denoise` running `unet` over overlapping windows of the latent."""

    def __init__(self, unet: Callable, size: int, overlap: int, wrap: bool, windows_per_call: int = 4,
                 roll: bool = True):
        if not 0 <= overlap < size:
            raise ValueError(f"window overlap must be in 0..{size - 1}, got {overlap}")
        self.unet, self.size, self.overlap, self.wrap = unet, size, overlap, wrap
        self.windows_per_call = windows_per_call
        self.roll = roll and wrap  # only wrapping windows can move without uncovering an edge
        self.calls = 0

    def __call__(self, latent, t, sketch_feat, context) -> torch.Tensor:
        height, width = latent.shape[-2:]
        if height <= self.size and width <= self.size:
            return self.unet(latent, t, sketch_feat, context)
        # Successive calls shift the grid by multiples of the golden ratio's fraction of a stride:
        # evenly spread shifts, whatever the number of steps. The first call's grid is offset by half.
        shift = (0.5 + 0.618034 * self.calls) % 1.0 if self.roll else 0.5
        self.calls += 1
        rows, cols = (self._window_rows(n, shift) for n in (height, width))
        windows = [(r, c) for r in rows for c in cols]
        ramp = self._ramp(len(rows[0]), len(cols[0]), latent)
        out = weight = None
        for first in range(0, len(windows), self.windows_per_call):
            chunk = windows[first:first + self.windows_per_call]
            k = len(chunk)
            results = self.unet(torch.cat([_crop(latent, r, c) for r, c in chunk]), t.repeat(k),
                                torch.cat([_crop(sketch_feat, r, c) for r, c in chunk]), context.repeat(k, 1, 1))
            if out is None:
                out = results.new_zeros(latent.shape[0], results.shape[1], height, width)
                weight = results.new_zeros(1, 1, height, width)
            for (r, c), result in zip(chunk, results.chunk(k)):
                _accumulate(out, result * ramp, r, c)
                _accumulate(weight, ramp, r, c)
        return out / weight

    def _window_rows(self, n: int, shift: float = 0.5) -> list[torch.Tensor]:
        """The latent rows (or columns) of each window along a side of n pixels; wrapping windows
        start `shift` of a stride after the wrap edge."""
        size, stride = min(self.size, n), self.size - self.overlap
        if n <= self.size:
            return [torch.arange(n)]
        if self.wrap:  # evenly spread, all the way round
            count = math.ceil(n / stride)
            starts = [round((i + shift) * n / count) for i in range(count)]
        else:
            count = math.ceil((n - size) / stride) + 1
            starts = [round(i * (n - size) / (count - 1)) for i in range(count)] if count > 1 else [0]
        return [torch.arange(s, s + size) % n for s in starts]

    def _ramp(self, height: int, width: int, like: torch.Tensor) -> torch.Tensor:
        """(1, 1, height, width) blending weights: 1 inside, falling linearly over `overlap` pixels
        to 1/(overlap+1) at the window's edges."""
        def side(n: int) -> torch.Tensor:
            d = torch.arange(n, dtype=like.dtype, device=like.device)
            return torch.clamp((torch.minimum(d, n - 1 - d) + 1) / (self.overlap + 1), max=1.0)
        return (side(height)[:, None] * side(width)[None, :])[None, None]


def _crop(x: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    return x[..., rows[:, None], cols[None, :]]


def _accumulate(target: torch.Tensor, values: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> None:
    """target[..., rows, cols] += values, where rows and cols may wrap (no index repeats within one)."""
    target[..., rows[:, None], cols[None, :]] += values
