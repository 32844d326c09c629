"""Samplers as functions of a denoiser, in k-diffusion's shape.

    denoise = guided_denoiser(model, cond, uncond, guidance)     # the UNet, guided, as x, t -> output
    callback = inpainting_callback(model, inpaint)               # MatFuse's volumetric inpainting
    x0 = sample_dpmpp_2m(model, denoise, x_T, steps=12, callback=callback)

Each sampler is one function with the same signature; diffusers' schedulers do the arithmetic, on
the model's own noise schedule (the checkpoint's alphas) and prediction type (noise or velocity).
`callback(i, t, x) -> x` runs before every step. With `init` (a latent) and `strength` < 1 a sampler
starts part-way (SDEdit: Meng et al. 2022, "SDEdit: Guided Image Synthesis and Editing with Stochastic
Differential Equations"): `x` is then the noise added to `init` at the first step kept, and only the
last `strength` of the steps run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from diffusers import DPMSolverMultistepScheduler, UniPCMultistepScheduler
from tqdm.auto import tqdm

from ..request import SAMPLERS as SAMPLER_NAMES
from .matfuse import MatFuseModel

Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x (B, C, h, w), t) -> UNet output
Callback = Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor]  # (step, t, x) -> x


@dataclass
class Conditioning:
    context: torch.Tensor  # (B, 3, D): [image, text, palette] tokens
    sketch_feat: torch.Tensor  # (B, 4, h, w): sketch features concatenated to the latent

    def select(self, i: int) -> "Conditioning":
        """The i-th sample's conditioning, batch dimension kept."""
        return Conditioning(self.context[i:i + 1], self.sketch_feat[i:i + 1])


@dataclass
class Inpainting:
    """Volumetric inpainting: latent channels / regions where `mask` is 1 are kept from `x0`."""
    x0: torch.Tensor  # (B, 12, h, w) quantized latent of the maps being edited
    mask: torch.Tensor  # (B, 12, h, w) 1 = keep, 0 = regenerate
    noise: Callable[[int], torch.Tensor]  # step index -> noise like x0 for q_sample


# --- the denoiser and the callback ------------------------------------------------------------
def guided_denoiser(model: MatFuseModel, cond: Conditioning, uncond: Conditioning,
                    guidance: torch.Tensor | float, unet: Callable | None = None) -> Denoiser:
    """Classifier-free guidance (Ho & Salimans 2022) e_u + s (e_c - e_u) with a per-sample scale s,
    as one UNet call on [uncond; cond]. It mixes the UNet's outputs, noise or velocity alike (both
    are affine in x0 given x_t). With every s = 1 the unconditional half is skipped. `unet`: a
    function like `model.denoise` (the default) on another backend (model/backends.py)."""
    unet = unet or model.denoise

    def denoise(x: torch.Tensor, t) -> torch.Tensor:
        scale = torch.as_tensor(guidance, dtype=x.dtype, device=x.device).reshape(-1, 1, 1, 1)
        t_batch = torch.full((x.shape[0],), int(t), device=x.device, dtype=torch.long)
        if not bool((scale != 1.0).any()):
            return unet(x, t_batch, cond.sketch_feat, cond.context)
        out_u, out_c = unet(torch.cat([x, x]), torch.cat([t_batch, t_batch]),
                            torch.cat([uncond.sketch_feat, cond.sketch_feat]),
                            torch.cat([uncond.context, cond.context])).chunk(2)
        return out_u + scale * (out_c - out_u)
    return denoise


def inpainting_callback(model: MatFuseModel, inpaint: Inpainting) -> Callback:
    """MatFuse's volumetric inpainting (Vecchio et al. 2024): before every step the kept latent
    cells are replaced by the source latent noised to the step's t, x = q(x0, t) m + x (1 - m)."""
    alphas = model.alphas_cumprod.detach().cpu()

    def blend(i: int, t, x: torch.Tensor) -> torch.Tensor:
        a = alphas[int(t)].to(x.device, torch.float64)
        noised = (a.sqrt() * inpaint.x0.double() + (1 - a).sqrt() * inpaint.noise(i).double()).to(x.dtype)
        return noised * inpaint.mask + (1 - inpaint.mask) * x
    return blend


# --- samplers ---------------------------------------------------------------------------------
def sample_ddim(model: MatFuseModel, denoise: Denoiser, x: torch.Tensor, steps: int,
                callback: Callback | None = None, progress: bool = True, **start) -> torch.Tensor:
    """Deterministic DDIM, eta 0 (Song, Meng & Ermon 2021), the paper's sampler: timesteps
    1, 21, ..., 981 for 50 steps, ending on the checkpoint's alpha_0. x (B, C, h, w) noise -> x_0."""
    return _run(model.scheduler(), denoise, x, steps, callback, progress, "DDIM", **start, eta=0.0)


def sample_dpmpp_2m(model: MatFuseModel, denoise: Denoiser, x: torch.Tensor, steps: int,
                    callback: Callback | None = None, progress: bool = True, karras: bool = False,
                    **start) -> torch.Tensor:
    """DPM-Solver++(2M), the second-order multistep solver of the diffusion ODE in data prediction
    (Lu et al. 2022, "DPM-Solver++: Fast Solver for Guided Sampling"); `karras`: the noise levels
    of Karras et al. 2022. First order on the last step, as the paper recommends for few steps."""
    scheduler = DPMSolverMultistepScheduler(**_schedule(model), algorithm_type="dpmsolver++", solver_order=2,
                                            use_karras_sigmas=karras, lower_order_final=True,
                                            final_sigmas_type="zero", timestep_spacing="trailing")
    return _run(scheduler, denoise, x, steps, callback, progress, "DPM++ 2M", **start)


def sample_unipc(model: MatFuseModel, denoise: Denoiser, x: torch.Tensor, steps: int,
                 callback: Callback | None = None, progress: bool = True, **start) -> torch.Tensor:
    """UniPC, a unified predictor-corrector of order 2 in data prediction (Zhao et al. 2023,
    "UniPC: A Unified Predictor-Corrector Framework for Fast Sampling of Diffusion Models")."""
    scheduler = UniPCMultistepScheduler(**_schedule(model), solver_order=2, predict_x0=True, solver_type="bh2",
                                        lower_order_final=True, final_sigmas_type="zero",
                                        timestep_spacing="trailing")
    return _run(scheduler, denoise, x, steps, callback, progress, "UniPC", **start)


SAMPLERS = {"ddim": sample_ddim, "dpmpp-2m": sample_dpmpp_2m, "unipc": sample_unipc}
assert tuple(SAMPLERS) == SAMPLER_NAMES, "request.SAMPLERS must name every sampler here"


def _schedule(model: MatFuseModel) -> dict:
    """The model's noise schedule for a diffusers scheduler: betas recovered from the checkpoint's
    alphas_cumprod, so every sampler walks the schedule the model was trained on."""
    a = model.alphas_cumprod.detach().cpu().double()
    betas = 1 - a / torch.cat([a.new_ones(1), a[:-1]])
    s = model.config.schedule
    return {"num_train_timesteps": s.timesteps, "trained_betas": betas.numpy(), "prediction_type": s.prediction_type}


def _run(scheduler, denoise: Denoiser, x: torch.Tensor, steps: int, callback: Callback | None, progress: bool,
         name: str, init: torch.Tensor | None = None, strength: float = 1.0, **step_kwargs) -> torch.Tensor:
    scheduler.set_timesteps(steps)
    timesteps = scheduler.timesteps
    if init is not None:  # SDEdit: skip the noisiest steps, start from init noised to the first one kept
        if not 0 < strength <= 1:
            raise ValueError(f"strength must be in (0, 1], got {strength}")
        first = min(round(len(timesteps) * (1 - strength)), len(timesteps) - 1)
        timesteps = timesteps[first:]
        if hasattr(scheduler, "set_begin_index"):  # multistep solvers count steps from here
            scheduler.set_begin_index(first)
        x = scheduler.add_noise(init, x, timesteps[:1])
    for i, t in enumerate(tqdm(timesteps, desc=name, disable=not progress, leave=False)):
        if callback is not None:
            x = callback(i, t, x)
        x = scheduler.step(denoise(x, t), t, x, **step_kwargs).prev_sample
    return x


@torch.no_grad()
def ddim_sample(model: MatFuseModel, x_t: torch.Tensor, cond: Conditioning, uncond: Conditioning,
                steps: int, guidance: torch.Tensor | float, inpaint: Inpainting | None = None,
                progress: bool = True) -> torch.Tensor:
    """The paper's guided DDIM with volumetric inpainting, in one call (the official code's sampler)."""
    callback = inpainting_callback(model, inpaint) if inpaint is not None else None
    return sample_ddim(model, guided_denoiser(model, cond, uncond, guidance), x_t, steps, callback, progress)
