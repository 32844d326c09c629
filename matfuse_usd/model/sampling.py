"""Samplers over a `MatFuseModel`; each one function with the same signature."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from tqdm.auto import tqdm

from .matfuse import MatFuseModel


@dataclass
class Conditioning:
    context: torch.Tensor  # (B, 3, D): [image, text, palette] tokens
    sketch_feat: torch.Tensor  # (B, 4, h, w): sketch features concatenated to the latent


@dataclass
class Inpainting:
    """Volumetric inpainting: latent channels / regions where `mask` is 1 are kept from `x0`."""
    x0: torch.Tensor  # (B, 12, h, w) quantized latent of the maps being edited
    mask: torch.Tensor  # (B, 12, h, w) 1 = keep, 0 = regenerate
    noise: Callable[[int], torch.Tensor]  # step index -> noise like x0 for q_sample


@torch.no_grad()
def ddim_sample(model: MatFuseModel, x_t: torch.Tensor, cond: Conditioning, uncond: Conditioning,
                steps: int, guidance: torch.Tensor | float, inpaint: Inpainting | None = None,
                progress: bool = True) -> torch.Tensor:
    """Deterministic DDIM (eta 0; Song et al. 2021) with classifier-free guidance
    e = e_u + s (e_c - e_u) (Ho & Salimans 2022) and, optionally, MatFuse's volumetric
    inpainting blend before every step (Vecchio et al. 2024).

    x_t (B, 12, h, w) initial noise; guidance a float or a (B,) tensor. Returns x_0 (B, 12, h, w).
    """
    scheduler = model.scheduler()
    scheduler.set_timesteps(steps)
    guidance = torch.as_tensor(guidance, dtype=x_t.dtype, device=x_t.device).reshape(-1, 1, 1, 1)
    guided = bool((guidance != 1.0).any())
    x = x_t
    for i, t in enumerate(tqdm(scheduler.timesteps, desc="DDIM", disable=not progress, leave=False)):
        if inpaint is not None:
            x = _q_sample(scheduler, inpaint.x0, t, inpaint.noise(i)) * inpaint.mask + (1 - inpaint.mask) * x
        t_batch = torch.full((x.shape[0],), int(t), device=x.device, dtype=torch.long)
        # Guidance mixes the UNet's outputs, noise or velocity alike (both are affine in x0 given x_t).
        if guided:  # one UNet call for [uncond; cond]
            out_u, out_c = model.denoise(torch.cat([x, x]), torch.cat([t_batch, t_batch]),
                                         torch.cat([uncond.sketch_feat, cond.sketch_feat]),
                                         torch.cat([uncond.context, cond.context])).chunk(2)
            out = out_u + guidance * (out_c - out_u)
        else:
            out = model.denoise(x, t_batch, cond.sketch_feat, cond.context)
        x = scheduler.step(out, t, x, eta=0.0).prev_sample
    return x


def _q_sample(scheduler, x0: torch.Tensor, t, noise: torch.Tensor) -> torch.Tensor:
    """sqrt(a_t) x0 + sqrt(1 - a_t) noise, with the checkpoint's alphas."""
    a = scheduler.alphas_cumprod[int(t)].to(x0.device, torch.float64)
    return (a.sqrt() * x0.double() + (1 - a).sqrt() * noise.double()).to(x0.dtype)
