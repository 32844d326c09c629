"""The default samplers' arithmetic on a model's own noise schedule, with the interface of a
diffusers scheduler (`set_timesteps`, `timesteps`, `step(...).prev_sample`, `add_noise`) so every
sampler runs the same loop: DDIM and DPM-Solver++ (2M, 3M), the same arithmetic as diffusers'
DDIMScheduler and DPMSolverMultistepScheduler with this package's settings (the tests compare them
bit for bit), without diffusers' import (about 4 s, most of a one-request command).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class SolverStep:
    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor


class DDIM:
    """Deterministic DDIM (Song, Meng & Ermon 2021, "Denoising Diffusion Implicit Models", eta 0).
    `alphas_cumprod` (T,) float32; "leading" spacing plus 1 (1, 21, ..., 981 for 50 of 1000 steps);
    the step past t = 1 lands on alphas_cumprod[0], as the official sampler's last alpha."""

    def __init__(self, alphas_cumprod: torch.Tensor, prediction_type: str = "epsilon"):
        self.alphas_cumprod = alphas_cumprod.detach().cpu().float().clone()
        self.final_alpha_cumprod = self.alphas_cumprod[0]
        self.prediction_type = prediction_type
        self.num_train_timesteps = len(self.alphas_cumprod)
        self.timesteps = torch.arange(self.num_train_timesteps).flip(0)
        self.num_inference_steps = None

    def set_timesteps(self, steps: int) -> None:
        if not 1 <= steps < self.num_train_timesteps:  # the spacing's +1 needs one timestep spare
            raise ValueError(f"DDIM runs 1 to {self.num_train_timesteps - 1} steps, not {steps}")
        self.num_inference_steps = steps
        ratio = self.num_train_timesteps // steps
        self.timesteps = torch.arange(steps, dtype=torch.int64).flip(0) * ratio + 1

    def step(self, model_output: torch.Tensor, timestep, sample: torch.Tensor, eta: float = 0.0) -> SolverStep:
        if eta != 0.0:
            raise ValueError("this DDIM is deterministic: eta must be 0")
        t = int(timestep)
        prev = t - self.num_train_timesteps // self.num_inference_steps
        a = self.alphas_cumprod[t]
        a_prev = self.alphas_cumprod[prev] if prev >= 0 else self.final_alpha_cumprod
        b = 1 - a
        if self.prediction_type == "epsilon":
            x0, eps = (sample - b ** 0.5 * model_output) / a ** 0.5, model_output
        elif self.prediction_type == "v_prediction":
            x0 = a ** 0.5 * sample - b ** 0.5 * model_output
            eps = a ** 0.5 * model_output + b ** 0.5 * sample
        else:
            raise ValueError(f"unknown prediction_type {self.prediction_type!r}")
        return SolverStep(a_prev ** 0.5 * x0 + (1 - a_prev) ** 0.5 * eps, x0)

    def add_noise(self, original: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """q(x_t | x_0): sqrt(a_t) x_0 + sqrt(1 - a_t) noise; timesteps (B,) or (1,)."""
        a = self.alphas_cumprod.to(original.device, original.dtype)[timesteps.to(original.device)]
        a = a.reshape(-1, *([1] * (original.ndim - 1)))
        return a ** 0.5 * original + (1 - a) ** 0.5 * noise


class DPMSolverPP:
    """DPM-Solver++ (Lu et al. 2022, "DPM-Solver++: Fast Solver for Guided Sampling of Diffusion
    Probabilistic Models"): the multistep solver of the diffusion ODE in data prediction, of `order`
    2 (2M, midpoint form) or 3 (3M). First order on the first step and on the last, which lands on
    sigma 0; 3M is second order on its second step and, under 15 steps, on the last but one (as
    diffusers' lower_order_final). "trailing" timesteps (T - 1, ..., ending near T / steps); with
    `karras` the noise levels of Karras et al. 2022 ("Elucidating the Design Space of
    Diffusion-Based Generative Models", rho 7) between the schedule's extremes."""

    def __init__(self, alphas_cumprod: torch.Tensor, prediction_type: str = "epsilon", karras: bool = False,
                 order: int = 2):
        if order not in (2, 3):
            raise ValueError(f"DPM-Solver++ here is of order 2 or 3, not {order}")
        # diffusers' arithmetic: betas recovered in float64, the cumulative product redone in float32
        a = alphas_cumprod.detach().cpu().double()
        betas = (1 - a / torch.cat([a.new_ones(1), a[:-1]])).float()
        self.alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)
        self.prediction_type, self.karras, self.order = prediction_type, karras, order
        self.num_train_timesteps = len(self.alphas_cumprod)
        self.timesteps = torch.arange(self.num_train_timesteps).flip(0)
        self.sigmas = ((1 - self.alphas_cumprod) / self.alphas_cumprod) ** 0.5
        self.begin_index = None

    def set_timesteps(self, steps: int) -> None:
        if not 1 <= steps <= self.num_train_timesteps:
            raise ValueError(f"DPM-Solver++ runs 1 to {self.num_train_timesteps} steps, not {steps}")
        train = self.num_train_timesteps
        sigmas = (((1 - self.alphas_cumprod) / self.alphas_cumprod) ** 0.5).numpy()  # float32, by timestep
        timesteps = np.arange(train, 0, -train / steps).round().astype(np.int64) - 1
        if self.karras:
            log_sigmas, rho = np.log(sigmas), 7.0
            ramp = np.linspace(0, 1, steps)
            high, low = float(sigmas[-1]) ** (1 / rho), float(sigmas[0]) ** (1 / rho)
            sigmas = (high + ramp * (low - high)) ** rho
            timesteps = np.array([_sigma_to_t(s, log_sigmas) for s in sigmas]).round()
        else:
            sigmas = np.interp(timesteps, np.arange(len(sigmas)), sigmas)
        self.sigmas = torch.from_numpy(np.concatenate([sigmas, [0.0]]).astype(np.float32))
        self.timesteps = torch.from_numpy(timesteps).to(torch.int64)
        self.outputs: list[torch.Tensor] = []  # the data predictions of the steps so far
        self.index = None

    def set_begin_index(self, index: int) -> None:
        """SDEdit's start: the first step run is the schedule's `index`-th."""
        self.begin_index = index

    def _alpha_sigma(self, i: int):
        alpha = 1 / ((self.sigmas[i] ** 2 + 1) ** 0.5)
        return alpha, self.sigmas[i] * alpha

    def _lambda(self, i: int) -> torch.Tensor:
        """log(alpha / sigma) at schedule index i: the solver's time variable."""
        alpha, sigma = self._alpha_sigma(i)
        return torch.log(alpha) - torch.log(sigma)

    def _index_of(self, timestep) -> int:
        matches = (self.timesteps == timestep).nonzero()
        if len(matches) == 0:
            return len(self.timesteps) - 1
        return matches[1 if len(matches) > 1 else 0].item()

    def step(self, model_output: torch.Tensor, timestep, sample: torch.Tensor) -> SolverStep:
        if self.index is None:
            self.index = self._index_of(timestep) if self.begin_index is None else self.begin_index
        i = self.index
        alpha_s, sigma_s = self._alpha_sigma(i)
        if self.prediction_type == "epsilon":
            x0 = (sample - sigma_s * model_output) / alpha_s
        elif self.prediction_type == "v_prediction":
            x0 = alpha_s * sample - sigma_s * model_output
        else:
            raise ValueError(f"unknown prediction_type {self.prediction_type!r}")
        self.outputs = [*self.outputs[1 - self.order:], x0]
        x = sample.to(torch.float32)
        alpha_t, sigma_t = self._alpha_sigma(i + 1)
        lambda_t, lambda_s = self._lambda(i + 1), self._lambda(i)
        h = lambda_t - lambda_s
        last = len(self.timesteps) - 1
        order = 1 if i == last else min(len(self.outputs), 2 if i == last - 1 and last < 14 else self.order)
        # The arithmetic in diffusers' order, so that the results agree bit for bit.
        if order == 1:
            prev = (sigma_t / sigma_s) * x - (alpha_t * (torch.exp(-h) - 1.0)) * x0
        elif order == 2:
            r0 = (lambda_s - self._lambda(i - 1)) / h
            d1 = (1.0 / r0) * (x0 - self.outputs[-2])
            prev = ((sigma_t / sigma_s) * x - (alpha_t * (torch.exp(-h) - 1.0)) * x0
                    - 0.5 * (alpha_t * (torch.exp(-h) - 1.0)) * d1)
        else:
            lambda_s1, lambda_s2 = self._lambda(i - 1), self._lambda(i - 2)
            r0, r1 = (lambda_s - lambda_s1) / h, (lambda_s1 - lambda_s2) / h
            d1_0, d1_1 = (1.0 / r0) * (x0 - self.outputs[-2]), (1.0 / r1) * (self.outputs[-2] - self.outputs[-3])
            d1 = d1_0 + (r0 / (r0 + r1)) * (d1_0 - d1_1)
            d2 = (1.0 / (r0 + r1)) * (d1_0 - d1_1)
            prev = ((sigma_t / sigma_s) * x - (alpha_t * (torch.exp(-h) - 1.0)) * x0
                    + (alpha_t * ((torch.exp(-h) - 1.0) / h + 1.0)) * d1
                    - (alpha_t * ((torch.exp(-h) - 1.0 + h) / h ** 2 - 0.5)) * d2)
        self.index += 1
        return SolverStep(prev.to(model_output.dtype), x0)

    def add_noise(self, original: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """q(x_t | x_0) at the schedule's noise level for `timesteps` (B,) or (1,)."""
        sigmas = self.sigmas.to(original.device, original.dtype)
        if self.begin_index is None:
            indices = [self._index_of(t) for t in timesteps]
        else:
            indices = [self.begin_index] * timesteps.shape[0]
        sigma = sigmas[indices].flatten().reshape(-1, *([1] * (original.ndim - 1)))
        alpha = 1 / ((sigma ** 2 + 1) ** 0.5)
        return alpha * original + sigma * alpha * noise


def _sigma_to_t(sigma: float, log_sigmas: np.ndarray) -> float:
    """The fractional timestep whose noise level is `sigma`, interpolating in log sigma."""
    log_sigma = np.log(np.maximum(sigma, 1e-10))
    dists = log_sigma - log_sigmas[:, np.newaxis]
    low = np.cumsum(dists >= 0, axis=0).argmax(axis=0).clip(max=log_sigmas.shape[0] - 2)
    w = np.clip((log_sigmas[low] - log_sigma) / (log_sigmas[low] - log_sigmas[low + 1]), 0, 1)
    return ((1 - w) * low + w * (low + 1)).reshape(np.shape(sigma))
