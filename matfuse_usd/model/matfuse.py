"""The whole MatFuse model: VQ, diffusion UNet, condition encoders and the noise schedule."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager, nullcontext

import torch
from torch import nn

from .conditions import ClipPromptTowers, OfflinePromptTowers, PaletteEncoder, SketchEncoder
from .config import MatFuseConfig, UNetConfig
from .memory import release_freed_memory
from .solvers import DDIM
from .tiled_vq import tiled_decode, tiled_pre_quant
from .unet import UNet
from .vq import MultiEncoderVQ


def build_unet(config: UNetConfig) -> UNet:
    """The LDM openaimodel UNet (unet.py: laid out as the official port to diffusers)."""
    unet = UNet(config)
    if config.density_condition:  # a new condition starts silent: a fine-tuned UNet begins as its init
        nn.init.zeros_(unet.class_embedding.linear_2.weight)
        nn.init.zeros_(unet.class_embedding.linear_2.bias)
    return unet


def density_label(density, batch: int) -> torch.Tensor:
    """Texel density (output pixels per native pixel, >= 1) -> (batch,) the UNet's class label,
    100 log2(density): 0 at the native scale, 300 at 8x, inside the timestep embedding's range."""
    density = torch.as_tensor(density, dtype=torch.float32).clamp(min=1.0)
    return (100.0 * torch.log2(density)).expand(batch)


def official_betas(schedule) -> torch.Tensor:
    """LDM's "linear" schedule (diffusers: scaled_linear), computed in float64 as the official code."""
    return torch.linspace(schedule.linear_start ** 0.5, schedule.linear_end ** 0.5, schedule.timesteps,
                          dtype=torch.float64, device="cpu") ** 2  # on meta, linspace imports torch._dynamo (2 s)


PREDICTION_TYPES = ("epsilon", "v_prediction")


class MatFuseModel(nn.Module):
    def __init__(self, config: MatFuseConfig, clip_dir=None):
        super().__init__()
        self.config = config
        self.vq = MultiEncoderVQ(config.vq)
        self.unet = build_unet(config.unet)
        c = config.conditions
        self.palette_encoder = PaletteEncoder(c.palette_colours, c.palette_hidden, config.unet.context_dim)
        self.sketch_encoder = SketchEncoder(c.sketch_channels)
        if c.prompt_encoder == "offline":
            self.prompts = OfflinePromptTowers(c, config.unet.context_dim)
        elif c.prompt_encoder == "clip":
            self.prompts = ClipPromptTowers(clip_dir)
        else:
            raise ValueError(f"unknown prompt_encoder {c.prompt_encoder!r} (expected 'offline' or 'clip')")
        if config.schedule.prediction_type not in PREDICTION_TYPES:
            raise ValueError(f"prediction_type must be one of {', '.join(PREDICTION_TYPES)}, "
                             f"not {config.schedule.prediction_type!r}")
        alphas = torch.cumprod(1.0 - official_betas(config.schedule), dim=0)
        self.register_buffer("alphas_cumprod", alphas.float())  # float64 cumprod stored float32, as official

    def scheduler(self) -> DDIM:
        """DDIM with the official sampler's spacing (1, 21, ..., 981 for 50 steps) and last alpha, on
        the checkpoint's own float32 alphas (bit-exact steps)."""
        return DDIM(self.alphas_cumprod, self.config.schedule.prediction_type)

    def to_latent(self, maps: torch.Tensor, tile: int | None = None, norm_sample: int = 1) -> torch.Tensor:
        """maps (B, 12, H, W) -> the diffusion latent: the quantized VQ latent times scale_factor (LDM's
        scale_by_std: unit variance, so the noise schedule means what it says). Encoded in tiles of
        `tile` map pixels when the maps are larger than that (as `from_latent`)."""
        if tile and max(maps.shape[-2:]) > tile:
            latent = self.vq.quantize(tiled_pre_quant(self.vq, maps, tile, norm_sample))[0]
        else:
            latent = self.vq.encode(maps)
        return latent * self.config.schedule.scale_factor

    def from_latent(self, latent: torch.Tensor, tile: int | None = None, norm_sample: int = 1,
                    decode: Callable | None = None) -> torch.Tensor:
        """The diffusion latent -> maps (B, 12, H, W); decoded in tiles of `tile` map pixels when the
        maps are larger than that (the same result within float rounding, a bounded working memory;
        with `norm_sample` > 1 the GroupNorm statistics are estimated from part of the map, faster).
        `decode`: a function like `self.vq.decode` for maps decoded whole (the backend's)."""
        latent = latent / self.config.schedule.scale_factor
        release_freed_memory()  # what the sampler freed, before the decoder's larger maps (memory.py)
        with autocast_to_weights(self.vq.post_quant_conv, latent.device):
            if tile and max(latent.shape[-2:]) * self.config.vq.downsample > tile:
                return tiled_decode(self.vq, latent, tile, norm_sample).float()
            return (decode or self.vq.decode)(latent).float()

    def context(self, image_tokens: torch.Tensor, text_tokens: torch.Tensor, palette: torch.Tensor,
                palette_strength: torch.Tensor | None = None) -> torch.Tensor:
        """-> (B, 3, D): [image, text, palette]. `palette_strength` (B,): how far each palette token
        goes from the absent palette's (1: as trained; less: a lighter hint)."""
        palette_tokens = self.palette_encoder(palette)
        if palette_strength is not None:
            absent = self.palette_encoder(torch.zeros_like(palette[:1]))
            palette_tokens = absent + palette_strength.to(palette_tokens)[:, None] * (palette_tokens - absent)
        return torch.stack([image_tokens, text_tokens, palette_tokens], dim=1)

    def denoise(self, latent: torch.Tensor, t: torch.Tensor, sketch_feat: torch.Tensor,
                context: torch.Tensor, density: float | torch.Tensor = 1.0) -> torch.Tensor:
        """The UNet's output (noise or velocity: `config.schedule.prediction_type`); the sketch
        features are concatenated after the 12 latent channels. `density` (a number or (B,)) is the
        texel density the latent is drawn at, for a UNet with `density_condition` (others ignore it)."""
        labels = None
        if self.config.unet.density_condition:
            labels = density_label(density, latent.shape[0]).to(latent.device)
        return self.unet(torch.cat([latent, sketch_feat], dim=1), t, encoder_hidden_states=context,
                         class_labels=labels).sample

    def training_target(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """What `denoise` learns to output for x_t = sqrt(a_t) x0 + sqrt(1 - a_t) noise; t (B,)."""
        if self.config.schedule.prediction_type == "epsilon":
            return noise
        a = self.alphas_cumprod.to(x0.device)[t].view(-1, 1, 1, 1)
        return a.sqrt() * noise - (1 - a).sqrt() * x0

    def predicted_x0(self, x_t: torch.Tensor, t: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
        """The x0 estimate implied by `denoise`'s output at x_t; t (B,)."""
        a = self.alphas_cumprod.to(x_t.device)[t].view(-1, 1, 1, 1)
        if self.config.schedule.prediction_type == "epsilon":
            return (x_t - (1 - a).sqrt() * output) / a.sqrt()
        return a.sqrt() * x_t - (1 - a).sqrt() * output


def store_autocast_weights(module: nn.Module, dtype: torch.dtype) -> set[str]:
    """Holds the weights and biases of `module`'s Conv2d and Linear layers in `dtype`: autocast casts
    them to it on every call anyway, so results under autocast are the same, in half the memory of
    fp32 (the official UNet: 1.58 GB -> 0.79 GB). Works on the meta device. -> their names."""
    names = set()
    for name, layer in module.named_modules():
        if isinstance(layer, (nn.Conv2d, nn.Linear)):
            layer.to(dtype)
            names.update(f"{name}.{p}" for p, _ in layer.named_parameters(recurse=False))
    return names


def autocast_to_weights(layer: nn.Module, device: torch.device):
    """Autocast to the dtype `layer`'s weights are held in (store_autocast_weights); nothing for fp32."""
    dtype = layer.weight.dtype
    return nullcontext() if dtype == torch.float32 else torch.autocast(device.type, dtype, cache_enabled=False)


@contextmanager
def circular_padding(*modules: nn.Module):
    """Within the block, every padded Conv2d of `modules` wraps around: outputs tile seamlessly."""
    changed = []
    for module in modules:
        for conv in module.modules():
            if isinstance(conv, nn.Conv2d) and conv.padding_mode != "circular" and any(p > 0 for p in conv.padding):
                changed.append((conv, conv.padding_mode))
                conv.padding_mode = "circular"
    try:
        yield
    finally:
        for conv, mode in changed:
            conv.padding_mode = mode
