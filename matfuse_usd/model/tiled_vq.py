"""Tiled VQ encoding and decoding: the working memory is that of one tile, whatever the map's size.

The convolutions are local, but the GroupNorms are not: each normalises with statistics of the whole
map, so naively processed tiles disagree at their seams. Here the tiles share exact statistics
instead. The decoder runs in stages: the 1x1 post-quant conv, conv_in and the middle block
(whose attention is global) at the latent's size, untiled; then one stage per up block (the previous
block's upsampler and this block's resnets; the last also norm_out and conv_out), each over tiles
with a halo that covers the stage's receptive field. Within a stage, each GroupNorm's statistics are
summed over every tile's core in one pass that stops at that norm; the pass after the last norm
writes the stage's output. The result is the untiled decode up to float rounding (~1e-6).

Each map's encoder runs the same way, mirrored: one tiled stage per down block that has a
downsampler (conv_in, its resnets and the downsampler), then the rest (the last block, the middle
block, norm_out, conv_out and the quant conv) at the latent's size, untiled. Tiles and halos of an
encoder stage start on even pixels, so that every tile's stride-2 downsampler samples the pixels the
whole map's does.

Cost: one pass per GroupNorm of a stage, each cut short at its norm: about 3x the untiled decode on
the shipped model. With `sample` (4 in the detail pass of large maps) the statistics passes run on
one in `sample` of the tiles a quarter of the core a side, spread over the map, and only the last
pass runs everywhere: about 1.2x the untiled decode, a result within 1-3 % of the maps' spread of
the exact one, and still seamless, since every tile shares the one estimate. What stays in memory
is each stage's input and the output maps; the largest stage input is half the map's size at the
last up block's width.
"""

from __future__ import annotations

import math
from fractions import Fraction

import torch
import torch.nn.functional as F
from torch import nn

from .layers import ResnetBlock2D, Upsample2D
from .vq import MultiEncoderVQ


class _Stop(Exception):
    """Raised by the GroupNorm whose statistics a pass gathers: the rest of the tile is not needed."""


class _SharedNorms:
    """A stage's GroupNorms, normalising with statistics summed over the cores of all tiles."""

    def __init__(self, modules: list[nn.Module]):
        self.norms = [m for module in modules for m in module.modules() if isinstance(m, nn.GroupNorm)]
        self.frozen: dict[nn.GroupNorm, tuple[torch.Tensor, torch.Tensor]] = {}  # norm -> (B, C, 1, 1) scale, shift
        self.core = (slice(None), slice(None))  # the current tile's core, in stage-input pixels
        self.tile_size = (1, 1)
        self._reset()

    def _reset(self):
        self.target: nn.GroupNorm | None = None
        self.total = self.total_sq = None
        self.count = 0

    def __enter__(self):
        for norm in self.norms:
            norm.forward = lambda x, norm=norm: self._normalise(norm, x)
        return self

    def __exit__(self, *exc):
        for norm in self.norms:
            del norm.forward

    def _normalise(self, norm: nn.GroupNorm, x: torch.Tensor) -> torch.Tensor:
        if norm in self.frozen:
            scale, shift = self.frozen[norm]
            return torch.addcmul(shift, x, scale)
        if self.target not in (None, norm):
            raise RuntimeError("tiles of one stage reached different GroupNorms first")
        self.target = norm
        s = Fraction(x.shape[-2], self.tile_size[0])  # this activation's scale relative to the stage input
        (y, x_) = self.core
        core = x[..., int(y.start * s):int(y.stop * s), int(x_.start * s):int(x_.stop * s)].double()
        groups = core.reshape(x.shape[0], norm.num_groups, -1)  # (B, G, C/G * h * w)
        total, total_sq = groups.sum(-1), groups.square().sum(-1)
        self.total = total if self.total is None else self.total + total
        self.total_sq = total_sq if self.total_sq is None else self.total_sq + total_sq
        self.count += groups.shape[-1]
        raise _Stop

    def freeze(self, dtype: torch.dtype) -> None:
        """Turn the summed statistics of this pass's norm into a per-channel affine map."""
        norm = self.target
        mean = self.total / self.count
        rstd = (self.total_sq / self.count - mean.square()).clamp_min(0).add(norm.eps).rsqrt()  # (B, G)
        per_group = norm.num_channels // norm.num_groups
        mean, rstd = (v.repeat_interleave(per_group, dim=1) for v in (mean, rstd))  # (B, C)
        weight = norm.weight.double() if norm.affine else torch.ones_like(rstd)
        bias = norm.bias.double() if norm.affine else torch.zeros_like(rstd)
        scale = rstd * weight
        shift = bias - mean * scale
        self.frozen[norm] = tuple(v.to(dtype)[:, :, None, None] for v in (scale, shift))
        self._reset()


def tiled_decode(vq: MultiEncoderVQ, latent: torch.Tensor, tile: int = 512, sample: int = 1) -> torch.Tensor:
    """latent (B, 12, h, w) -> maps (B, 12, 8h, 8w), decoded in tiles of about `tile` map pixels.

    Equal to `vq.decode(latent)` within float rounding, including under `circular_padding`; with
    `sample` > 1 the GroupNorm statistics come from one part in `sample` of each large stage."""
    decoder = vq.decoder
    circular = any(isinstance(m, nn.Conv2d) and m.padding_mode == "circular" for m in decoder.modules())
    x = decoder.mid_block(decoder.conv_in(vq.post_quant_conv(latent)), None)
    final_scale = vq.config.downsample  # map pixels per latent pixel
    for stage, scale in _decoder_stages(decoder):
        core = max(1, tile // (final_scale // scale))  # stage-input pixels per tile side
        x = _run_stage(stage, x, core, _halo(stage), circular, sample=sample)
    return x


def tiled_pre_quant(vq: MultiEncoderVQ, maps: torch.Tensor, tile: int = 512, sample: int = 1) -> torch.Tensor:
    """maps (B, 12, H, W) -> `vq.pre_quant(maps)` (B, latent_channels, H/8, W/8), each map's encoder
    run in tiles of about `tile` map pixels. H and W must be multiples of the VQ's downsampling.
    `sample` as in `tiled_decode`."""
    vq._load_deferred()
    c = vq.config.in_channels
    parts = []
    for i, (encoder, quant_conv) in enumerate(zip(vq.encoders, vq.quant_convs)):
        circular = any(isinstance(m, nn.Conv2d) and m.padding_mode == "circular" for m in encoder.modules())
        x = maps[:, c * i:c * (i + 1)]
        stages, rest = _encoder_stages(encoder)
        for k, stage in enumerate(stages):
            core = max(2, tile >> k) // 2 * 2  # stage-input pixels per tile side, even
            x = _run_stage(stage, x, core, _halo(stage, align=2), circular, align=2, sample=sample)
        for module in rest:
            x = module(x, None) if isinstance(module, ResnetBlock2D) else module(x)
        parts.append(quant_conv(x))
    return torch.cat(parts, dim=1)


def _encoder_stages(encoder) -> tuple[list[list[nn.Module]], list[nn.Module]]:
    """(the tiled stages, one per down block with a downsampler; what follows, at the latent's size)."""
    stages, current = [], [encoder.conv_in]
    for block in encoder.down_blocks:
        current += list(block.resnets)
        if block.downsamplers:
            stages.append(current + list(block.downsamplers))
            current = []
    return stages, current + [encoder.mid_block, encoder.conv_norm_out, encoder.conv_act, encoder.conv_out]


def _decoder_stages(decoder) -> list[tuple[list[nn.Module], int]]:
    """The decoder after its middle block as (modules, scale of the stage input over the latent)."""
    stages, previous, scale = [], [], 1
    for block in decoder.up_blocks:
        stages.append((previous + list(block.resnets), scale // 2 if previous else scale))
        previous = list(block.upsamplers or [])
        scale *= 2 if previous else 1
    stages[-1][0].extend(previous + [decoder.conv_norm_out, decoder.conv_act, decoder.conv_out])
    return stages


def _halo(stage: list[nn.Module], align: int = 1) -> int:
    """Stage-input pixels a tile needs around its core, rounded up to a multiple of `align`: every
    k x k conv reaches k // 2 pixels at its own resolution, which is finer than the stage input's
    after an upsampler; a strided one (a downsampler, padded on one side only) reaches k - 1."""
    reach, factor = 0.0, 1
    for module in stage:
        for m in module.modules():
            if isinstance(m, nn.Conv2d):
                k = m.kernel_size[0]
                reach += (k - 1 if m.stride[0] > 1 else k // 2) / factor
        if isinstance(module, Upsample2D):
            factor *= 2
    return math.ceil(reach / align) * align


def _grid(height: int, width: int, core: int) -> list[tuple[int, int, int, int]]:
    """Tiles (y0, x0, y1, x1) of at most core x core pixels covering height x width."""
    return [(y, x, min(y + core, height), min(x + core, width))
            for y in range(0, height, core) for x in range(0, width, core)]


def _statistics_tiles(height: int, width: int, core: int, align: int, sample: int) -> list[tuple[int, int, int, int]]:
    """The tiles whose cores give a stage's GroupNorm statistics: every tile of the grid, or with
    `sample` > 1 one in `sample` of the tiles a quarter of the core a side, on diagonals (each row
    and each column holds its share: small, evenly spread tiles follow a material whose colours
    drift across the map better than a few large ones), where there are `sample` or more a side."""
    if sample <= 1:
        return _grid(height, width, core)
    quarter = max(align, core // 4 // align * align)
    grid = _grid(height, width, quarter)
    rows, cols = math.ceil(height / quarter), math.ceil(width / quarter)
    if min(rows, cols) < sample:
        return _grid(height, width, core)
    return [tile for k, tile in enumerate(grid) if (k // cols + k % cols) % sample == 0]


def _run_stage(stage: list[nn.Module], x: torch.Tensor, core: int, halo: int, circular: bool,
               align: int = 1, sample: int = 1) -> torch.Tensor:
    height, width = x.shape[-2:]
    source = F.pad(x, (halo,) * 4, mode="circular") if circular else x
    offset = halo if circular else 0  # where pixel (0, 0) of x sits in source

    def forward(tile: tuple[int, int, int, int]):
        """The stage on the tile with its halo, clipped to the map where it does not wrap around:
        (output, its scale over the input, the core's slices in the output)."""
        y0, x0, y1, x1 = tile
        ty0, tx0 = max(y0 + offset - halo, 0), max(x0 + offset - halo, 0)
        ty1, tx1 = min(y1 + offset + halo, source.shape[-2]), min(x1 + offset + halo, source.shape[-1])
        tensor = source[..., ty0:ty1, tx0:tx1]
        cy, cx = y0 + offset - ty0, x0 + offset - tx0
        norms.core = (slice(cy, cy + y1 - y0), slice(cx, cx + x1 - x0))
        norms.tile_size = tensor.shape[-2:]
        for module in stage:
            tensor = module(tensor, None) if isinstance(module, ResnetBlock2D) else module(tensor)
        s = Fraction(tensor.shape[-2], ty1 - ty0)  # 2 after an upsampler, 1/2 after a downsampler
        return tensor, s, (slice(int(cy * s), int((cy + y1 - y0) * s)), slice(int(cx * s), int((cx + x1 - x0) * s)))

    with _SharedNorms(stage) as norms:
        # One pass per GroupNorm, each stopped at its norm once it has added its tiles' statistics.
        statistics_tiles = _statistics_tiles(height, width, core, align, sample)
        while len(norms.frozen) < len(norms.norms):
            for tile in statistics_tiles:
                try:
                    forward(tile)
                except _Stop:
                    continue
            if norms.target is None:  # a norm the stage never reaches
                break
            norms.freeze(x.dtype)
        out = None
        for tile in _grid(height, width, core):
            result, s, (ry, rx) = forward(tile)
            y0, x0, y1, x1 = (int(v * s) for v in tile)
            if out is None:
                out = result.new_empty(*result.shape[:2], int(height * s), int(width * s))
            out[..., y0:y1, x0:x1] = result[..., ry, rx]
        return out
