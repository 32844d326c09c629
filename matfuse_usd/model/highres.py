"""Maps larger than the model's native tile, in two passes: structure first, detail after.

The material's layout comes from a pass at the model's native texel density (`structure_size`: the
request's extent in native tiles), so a 256^2 preview and its 2048^2 final are the same material. Its
latent is then upsampled to the requested size (up to 2x; beyond, its maps are resized and encoded
again, which kept more detail at 4x and costs 1.5x the time), and detail is added by a short
diffusion from part-way (SDEdit: Meng et al. 2022; guided only from maps encoded again), on the
whole latent up to twice the native side and over overlapping windows of the native size beyond
(MultiDiffusion, model/windows.py), which wrap around for tileable maps. The UNet never sees more
than four native tiles' area, the VQ runs in tiles (model/tiled_vq.py): memory follows the map,
not the square of it. A UNet with a density condition (model/config.py) is told the texel density
the windows are drawn at (the final size over the structure's).
"""

from __future__ import annotations

import contextlib
import functools
import math
from fractions import Fraction
from typing import Callable

import torch
import torch.nn.functional as F

from .matfuse import MatFuseModel, circular_padding
from .sampling import SCHEDULES, Conditioning, guided_denoiser, sample
from .windows import WindowedUNet

DETAIL_STRENGTH = 0.3  # the share of the sampler's steps the detail pass runs (0.5 invented cells in cells)
# The tiled VQ of the detail pass takes its GroupNorm statistics from a quarter of the map: twice as
# fast, and what the estimate moves is low frequencies, which keep_structure replaces anyway.
NORM_SAMPLE = 4


def structure_size(resolution: int, extent: float, native: int, step: int) -> int:
    """Map pixels of the structure pass: `extent` native tiles at the native density, a multiple
    of `step` (the VQ's downsampling)."""
    return max(step, round(extent * native / step) * step)


def detail_density(size: int, structure: int) -> float:
    """The texel density the detail pass draws at: output pixels per pixel of the structure pass."""
    return size / structure


def resize_maps(packed: torch.Tensor, size: int, wrap: bool) -> torch.Tensor:
    """packed maps (B, C, h, h) -> (B, C, size, size): bicubic up, area average down. With `wrap` the
    upsampling reads across the edges, so tileable maps stay tileable."""
    h = packed.shape[-1]
    if size == h:
        return packed
    if size < h:
        return F.interpolate(packed, size=(size, size), mode="area")
    return upsample(packed, size, wrap).clamp(-1, 1)


def upsample(packed: torch.Tensor, size: int, wrap: bool) -> torch.Tensor:
    """(B, C, h, h) -> (B, C, size, size) bicubic, size > h; with `wrap` across the edges."""
    h = packed.shape[-1]
    scale = Fraction(size, h)
    # A pad of whole input pixels that is also whole output pixels: bicubic reaches 2 input pixels.
    pad = scale.denominator * math.ceil(2 / scale.denominator)
    padded = F.pad(packed, (pad,) * 4, mode="circular" if wrap else "replicate")
    crop = int(pad * scale)
    up = F.interpolate(padded, size=(size + 2 * crop,) * 2, mode="bicubic", align_corners=False)
    return up[..., crop:crop + size, crop:crop + size]


@torch.no_grad()
def add_detail(model: MatFuseModel, unet: Callable, coarse: torch.Tensor, size: int, cond: Conditioning,
               uncond: Conditioning, guidance: float, sampler: str, steps: int, noise: torch.Tensor,
               tileable: bool, strength: float = DETAIL_STRENGTH, tile: int | None = 512,
               norm_sample: int = NORM_SAMPLE, structure: torch.Tensor | None = None,
               decode: Callable | None = None) -> torch.Tensor:
    """The detail pass of one material: coarse packed maps (1, 12, h, h) in [-1, 1] -> (1, 12, size,
    size). `cond` and `uncond` are the structure pass's, sketch features at its latent size; `noise`
    (1, 12, size/8, size/8); `unet` and `decode` functions like `model.denoise` and
    `model.vq.decode` (the backend's; None: the decoder's own). `structure`:
    the structure pass's latent (1, 12, h/8, h/8), upsampled to start from and sampled unguided;
    None: the coarse maps resized and encoded, sampled with `guidance`."""
    if structure is not None:  # no VQ encode at the final size
        init = upsample(structure, size // model.config.vq.downsample, tileable)
        # Guidance only where it adds detail: from the latent (up to 2x) the conditional UNet alone
        # gives the same maps at half the calls; from maps encoded again (4x, 8x) guided wood and
        # stone kept 1.4-2.2x the fine detail (matfuse_lab/notes/model_measurements.md).
        guidance = 1.0
    else:
        with circular_padding(model.vq) if tileable else contextlib.nullcontext():
            init = model.to_latent(resize_maps(coarse, size, tileable), tile=tile, norm_sample=norm_sample)
    latent = init.shape[-1]

    def at_size(c: Conditioning) -> Conditioning:  # the sketch features of each window's part
        return Conditioning(c.context, F.interpolate(c.sketch_feat, size=(latent, latent), mode="bilinear",
                                                     align_corners=False))
    if model.config.unet.density_condition:
        unet = functools.partial(unet, density=detail_density(size, coarse.shape[-1]))
    window = model.config.resolution // model.config.vq.downsample
    whole = latent <= 2 * window  # one call on the whole latent: half the time of nine windows
    if not whole:  # no circular convs: the windows wrap
        unet = WindowedUNet(unet, window, window // 4, wrap=tileable)
    denoise = guided_denoiser(model, at_size(cond), at_size(uncond), guidance, unet)
    schedule = SCHEDULES[sampler](model, steps, strength)
    with circular_padding(model.unet) if whole and tileable else contextlib.nullcontext():
        x0 = sample(denoise, schedule.start(init, noise.to(init)), schedule, progress=False)
    with circular_padding(model.vq.decoder) if tileable else contextlib.nullcontext():
        detailed = model.from_latent(x0, tile=tile, norm_sample=norm_sample, decode=decode)
    return keep_structure(detailed, coarse, tileable)


def keep_structure(detailed: torch.Tensor, coarse: torch.Tensor, wrap: bool) -> torch.Tensor:
    """The detail pass's frequencies above what the coarse maps can hold, over the coarse maps'
    own: detailed - up(down(detailed)) + up(coarse). The VQ's round trip and the pass itself drift
    colours and shapes a little; this keeps the layout and colours of the structure pass (a box
    downsample of the result is the coarse maps again, up to the resampling filters)."""
    h = coarse.shape[-1]
    detailed -= resize_maps(resize_maps(detailed, h, wrap), detailed.shape[-1], wrap)
    detailed += resize_maps(coarse, detailed.shape[-1], wrap)
    return detailed.clamp_(-1, 1)
