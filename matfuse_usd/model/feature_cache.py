"""Feature caching across adjacent sampling steps (DeepCache: Ma, Fang & Wang 2024, "DeepCache:
Accelerating Diffusion Models for Free").

From one step to the next the UNet's deep features change slowly and its shallow ones do not. Every
`interval`-th call runs the whole UNet and keeps what enters its last up block (the deep branch's
output); the calls between run only the shallow branch (conv_in, the first down block, the last up
block and the output head) on the kept features. Optional, off by default: README "Samplers" gives
what it costs in quality. Runs on the eager UNet.
"""

from __future__ import annotations

import torch

from .matfuse import MatFuseModel, density_label


class CachedUNet:
    """A function like `model.denoise`, for one sampling run (it counts the calls)."""

    def __init__(self, model: MatFuseModel, interval: int):
        if interval < 1:
            raise ValueError(f"feature cache interval must be >= 1, got {interval}")
        self.model, self.interval = model, interval
        self.calls = 0
        self.deep: torch.Tensor | None = None  # (B, C, h, w) input of the last up block at the last full call

    def __call__(self, latent, t, sketch_feat, context, density: float = 1.0) -> torch.Tensor:
        x = torch.cat([latent, sketch_feat], dim=1)
        full = self.calls % self.interval == 0 or self.deep is None or self.deep.shape[0] != x.shape[0]
        self.calls += 1
        labels = density_label(density, x.shape[0]) if self.model.config.unet.density_condition else None
        return self.full(x, t, context, labels) if full else self.shallow(x, t, context, labels)

    def full(self, x, t, context, labels=None) -> torch.Tensor:
        kept = {}
        handle = self.model.unet.up_blocks[-1].register_forward_pre_hook(
            lambda module, args: kept.update(deep=args[0]))
        try:
            out = self.model.unet(x, t, context, labels).sample
        finally:
            handle.remove()
        self.deep = kept["deep"]
        return out

    def shallow(self, x, t, context, labels=None) -> torch.Tensor:
        unet = self.model.unet
        emb = unet.embedding(x, t, labels)
        h = unet.conv_in(x)
        first, last = unet.down_blocks[0], unet.up_blocks[-1]
        _, skips = first(h, emb, context)
        # The last up block takes conv_in's output and the first block's resnet outputs, in order.
        skips = ((h,) + tuple(skips))[:len(last.resnets)]
        out = last(self.deep, emb, skips, context)
        return unet.conv_out(unet.conv_act(unet.conv_norm_out(out)))
