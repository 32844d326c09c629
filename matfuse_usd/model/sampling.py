"""Samplers in k-diffusion's shape: a denoiser, a start and a schedule built outside.

    denoise = guided_denoiser(model, cond, uncond, guidance)     # the UNet, guided: x, t -> output
    schedule = SCHEDULES["dpmpp-2m"](model, steps=8)             # the sampler, on the model's schedule
    x0 = sample(denoise, x_T, schedule, callback=show)           # show({"x", "i", "t", "denoised"})

One schedule builder per sampler, the paper named in its docstring; solvers.py (DDIM, DPM++ 2M)
and diffusers' UniPCMultistepScheduler do the arithmetic, on the model's own noise schedule (the
checkpoint's alphas) and prediction type (noise or velocity). `callback` only observes (a live
preview: `denoised` is the step's x0 estimate).
With `strength` < 1 a schedule starts part-way (SDEdit: Meng et al. 2022, "SDEdit: Guided Image
Synthesis and Editing with Stochastic Differential Equations"): `schedule.start(init, noise)` is
the start, and only the last `strength` of the steps run.

MatFuse's volumetric inpainting is `inpaint=` of `sample`, not a denoiser wrapper: it replaces the
kept latent cells of the sampler's own x before each step, as the official code does (the parity
tests hold it bit-identical), and a wrapper only sees the UNet's input, not the x the scheduler
steps from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from tqdm.auto import tqdm

from ..limits import SAMPLERS as SAMPLER_NAMES
from .matfuse import MatFuseModel
from .solvers import DPMSolverPP

Denoiser = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x (B, C, h, w), t) -> UNet output
Callback = Callable[[dict], None]  # {"x", "i", "t", "denoised"}: observes a step, returns nothing
Replacement = Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor]  # (step, t, x) -> x before the step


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


# --- the denoiser and the inpainting ------------------------------------------------------------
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


def volumetric_inpainting(model: MatFuseModel, inpaint: Inpainting) -> Replacement:
    """MatFuse's volumetric inpainting (Vecchio et al. 2024): before every step the kept latent
    cells are replaced by the source latent noised to the step's t, x = q(x0, t) m + x (1 - m)."""
    alphas = model.alphas_cumprod.detach().cpu()

    def blend(i: int, t, x: torch.Tensor) -> torch.Tensor:
        a = alphas[int(t)].to(x.device, torch.float64)
        noised = (a.sqrt() * inpaint.x0.double() + (1 - a).sqrt() * inpaint.noise(i).double()).to(x.dtype)
        return noised * inpaint.mask + (1 - inpaint.mask) * x
    return blend


# --- schedules: one per sampler ------------------------------------------------------------
@dataclass
class Schedule:
    """A sampler's configured scheduler and the timesteps it runs. Runs once: the multistep solvers
    keep their history in it."""
    name: str
    scheduler: object  # a diffusers scheduler, its timesteps set
    timesteps: torch.Tensor  # the steps that run: all, or the last `strength` of them
    alphas_cumprod: torch.Tensor  # the model's, for the x0 estimate shown to callbacks
    prediction_type: str  # "epsilon" or "v_prediction"
    step_kwargs: dict

    def start(self, init: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """SDEdit's start: `init` noised to the first step kept."""
        return self.scheduler.add_noise(init, noise, self.timesteps[:1])

    def denoised(self, x: torch.Tensor, output: torch.Tensor, t) -> torch.Tensor:
        """The x0 estimate of a step from the UNet's output (noise or velocity)."""
        a = self.alphas_cumprod[int(t)].to(x.device, x.dtype)
        if self.prediction_type == "v_prediction":
            return a.sqrt() * x - (1 - a).sqrt() * output
        return (x - (1 - a).sqrt() * output) / a.sqrt()


def ddim_schedule(model: MatFuseModel, steps: int, strength: float = 1.0) -> Schedule:
    """Deterministic DDIM, eta 0 (Song, Meng & Ermon 2021, "Denoising Diffusion Implicit Models"),
    the paper's sampler: timesteps 1, 21, ..., 981 for 50 steps, ending on the checkpoint's alpha_0."""
    return _schedule("DDIM", model, model.scheduler(), steps, strength, eta=0.0)


def dpmpp_2m_schedule(model: MatFuseModel, steps: int, strength: float = 1.0, karras: bool = False) -> Schedule:
    """DPM-Solver++(2M), the second-order multistep solver of the diffusion ODE in data prediction
    (Lu et al. 2022, "DPM-Solver++: Fast Solver for Guided Sampling"); `karras`: the noise levels
    of Karras et al. 2022. First order on the last step, as the paper recommends for few steps."""
    scheduler = DPMSolverPP(model.alphas_cumprod, model.config.schedule.prediction_type, karras)
    return _schedule("DPM++ 2M", model, scheduler, steps, strength)


def unipc_schedule(model: MatFuseModel, steps: int, strength: float = 1.0) -> Schedule:
    """UniPC, a unified predictor-corrector of order 2 in data prediction (Zhao et al. 2023,
    "UniPC: A Unified Predictor-Corrector Framework for Fast Sampling of Diffusion Models"). Runs on
    diffusers' scheduler: choosing it costs the command diffusers' import, about 4 s."""
    from diffusers import UniPCMultistepScheduler  # the official extra: only when UniPC is chosen

    scheduler = UniPCMultistepScheduler(**_betas(model), solver_order=2, predict_x0=True, solver_type="bh2",
                                        lower_order_final=True, final_sigmas_type="zero",
                                        timestep_spacing="trailing")
    return _schedule("UniPC", model, scheduler, steps, strength)


SCHEDULES = {"ddim": ddim_schedule, "dpmpp-2m": dpmpp_2m_schedule, "unipc": unipc_schedule}
assert tuple(SCHEDULES) == SAMPLER_NAMES, "limits.SAMPLERS must name every sampler here"


def _betas(model: MatFuseModel) -> dict:
    """The model's noise schedule for diffusers' UniPC: betas recovered from the checkpoint's
    alphas_cumprod, so every sampler walks the schedule the model was trained on."""
    a = model.alphas_cumprod.detach().cpu().double()
    betas = 1 - a / torch.cat([a.new_ones(1), a[:-1]])
    s = model.config.schedule
    return {"num_train_timesteps": s.timesteps, "trained_betas": betas.numpy(), "prediction_type": s.prediction_type}


def _schedule(name: str, model: MatFuseModel, scheduler, steps: int, strength: float, **step_kwargs) -> Schedule:
    if not 0 < strength <= 1:
        raise ValueError(f"strength must be in (0, 1], got {strength}")
    scheduler.set_timesteps(steps)
    timesteps = scheduler.timesteps
    if strength < 1:  # SDEdit: skip the noisiest steps
        first = min(round(len(timesteps) * (1 - strength)), len(timesteps) - 1)
        timesteps = timesteps[first:]
        if hasattr(scheduler, "set_begin_index"):  # multistep solvers count steps from here
            scheduler.set_begin_index(first)
    return Schedule(name, scheduler, timesteps, model.alphas_cumprod.detach().cpu(),
                    model.config.schedule.prediction_type, step_kwargs)


# --- the sampler ------------------------------------------------------------------------------
def sample(denoise: Denoiser, x: torch.Tensor, schedule: Schedule, callback: Callback | None = None,
           inpaint: Replacement | None = None, progress: bool = True) -> torch.Tensor:
    """Run `schedule` from x (B, C, h, w): noise, or `schedule.start(init, noise)` -> x_0.
    `inpaint` replaces x before each step (volumetric inpainting); `callback` observes each step."""
    for i, t in enumerate(tqdm(schedule.timesteps, desc=schedule.name, disable=not progress, leave=False)):
        if inpaint is not None:
            x = inpaint(i, t, x)
        output = denoise(x, t)
        if callback is not None:
            callback({"x": x, "i": i, "t": t, "denoised": schedule.denoised(x, output, t)})
        x = schedule.scheduler.step(output, t, x, **schedule.step_kwargs).prev_sample
    return x


@torch.no_grad()
def ddim_sample(model: MatFuseModel, x_t: torch.Tensor, cond: Conditioning, uncond: Conditioning,
                steps: int, guidance: torch.Tensor | float, inpaint: Inpainting | None = None,
                progress: bool = True) -> torch.Tensor:
    """The paper's guided DDIM with volumetric inpainting, in one call (the official code's sampler)."""
    blend = volumetric_inpainting(model, inpaint) if inpaint is not None else None
    return sample(guided_denoiser(model, cond, uncond, guidance), x_t, ddim_schedule(model, steps), inpaint=blend,
                  progress=progress)
