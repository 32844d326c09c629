"""MatFuse's multi-encoder VQ compression model (Vecchio et al., CVPR 2024, Sec. 3.1).

Each SVBRDF map has its own encoder (the LDM `Encoder` of autoencoder.py), 1x1 `quant_conv` and
codebook; the four quantized latents are concatenated and decoded together by one shared
decoder that outputs all 12 channels. The diffusion model works on the quantized latent.
"""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from .autoencoder import Decoder, Encoder
from .config import MAPS, VQConfig
from .layers import Downsample2D


class Codebook(nn.Module):
    """Nearest-neighbour vector quantizer (taming-transformers' VQ, beta 0.25).

    `legacy` puts beta on the codebook term, as the official checkpoint was trained; the VQ-VAE
    paper's form (legacy False) puts it on the commitment term, so the codes follow the encoder
    rather than the encoder collapsing onto a few codes. Only training sees the difference."""

    def __init__(self, n_embed: int, dim: int, beta: float = 0.25, legacy: bool = True):
        super().__init__()
        self.beta, self.legacy = beta, legacy
        # Not Embedding's own init: on the meta device its normal_ imports torch._dynamo (2 s). A real
        # tensor still draws it, so that a seed gives the models it always gave.
        self.embedding = nn.Embedding(n_embed, dim, _weight=torch.empty(n_embed, dim))
        if not self.embedding.weight.is_meta:
            nn.init.normal_(self.embedding.weight)
        nn.init.uniform_(self.embedding.weight, -1.0 / n_embed, 1.0 / n_embed)

    def indices(self, z: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
        """z (B, C, H, W) -> (B*H*W,) codebook rows by argmin |z|^2 + |e|^2 - 2 z.e (first on ties),
        `chunk` vectors at a time (a 4096^2 map's whole distance matrix would take 4 GB)."""
        flat = z.permute(0, 2, 3, 1).reshape(-1, z.shape[1])
        e = self.embedding.weight
        e_sq = e.pow(2).sum(1)
        return torch.cat([(part.pow(2).sum(1, keepdim=True) + e_sq - 2 * part @ e.t()).argmin(dim=1)
                          for part in flat.split(chunk)])

    def forward(self, z: torch.Tensor):
        """-> (quantized z with straight-through gradient, codebook + commitment loss, indices)."""
        idx = self.indices(z)
        b, c, h, w = z.shape
        zq = self.embedding(idx).view(b, h, w, c).permute(0, 3, 1, 2)
        commitment, codebook = F.mse_loss(zq.detach(), z), F.mse_loss(zq, z.detach())
        loss = commitment + self.beta * codebook if self.legacy else codebook + self.beta * commitment
        return z + (zq - z).detach(), loss, idx


def replicate_borders(module: nn.Module) -> None:
    """Pad every 3x3 convolution by repeating the border, not with zeros: a constant map then gives
    constant features, so GroupNorm statistics, and the result, do not depend on the map's size."""
    for m in module.modules():
        if isinstance(m, Downsample2D) and m.padding == 0:  # its zero pad is right/bottom only
            c = m.conv
            m.conv, m.padding = nn.Conv2d(c.in_channels, c.out_channels, 3, stride=2, padding=1), 1
        if isinstance(m, nn.Conv2d) and m.padding != (0, 0):
            m.padding_mode = "replicate"


class MultiEncoderVQ(nn.Module):
    def __init__(self, config: VQConfig):
        super().__init__()
        self.config = config
        blocks = config.block_out_channels
        self.encoders = nn.ModuleList(
            Encoder(config.in_channels, config.z_channels, blocks, config.num_res_blocks, config.norm_groups,
                    config.mid_attention)
            for _ in range(MAPS))
        self.quant_convs = nn.ModuleList(nn.Conv2d(config.z_channels, d, 1) for d in config.embed_dims)
        self.codebooks = nn.ModuleList(Codebook(config.n_embed, d) for d in config.embed_dims)
        self.post_quant_conv = nn.Conv2d(config.latent_channels, config.z_channels, 1)
        self.decoder = Decoder(config.z_channels, config.out_ch, blocks, config.num_res_blocks, config.norm_groups,
                               config.mid_attention)
        if config.padding == "replicate":
            replicate_borders(self)
        elif config.padding != "zeros":
            raise ValueError(f"VQ padding must be 'zeros' or 'replicate', got {config.padding!r}")

    def defer_encoders(self, read: Callable[[], dict]) -> None:
        """Leave the encoders, quant convs and codebooks unread until something is encoded or the
        state is saved: their memory is allocated but never touched (so not resident) till then.
        `read()` returns their tensors keyed as in this module's state_dict."""
        for part in (self.encoders, self.quant_convs, self.codebooks):
            for module in part.modules():  # not to_empty: its empty_like of meta tensors imports torch.fx (0.6 s)
                for name, p in module.named_parameters(recurse=False):
                    setattr(module, name, nn.Parameter(torch.empty(p.shape, dtype=p.dtype), p.requires_grad))
                for name, b in module.named_buffers(recurse=False):
                    setattr(module, name, torch.empty(b.shape, dtype=b.dtype))
        self._read_encoders = read
        self.register_state_dict_pre_hook(lambda module, *_: module._load_deferred())

    def _load_deferred(self) -> None:
        read = getattr(self, "_read_encoders", None)
        if read is None:
            return
        own = dict(self.named_parameters()) | dict(self.named_buffers())
        with torch.no_grad():
            for key, value in read().items():  # a failed read leaves them deferred, never half-used
                own[key].copy_(value)
        self._read_encoders = None

    def pre_quant(self, maps: torch.Tensor) -> torch.Tensor:
        """maps (B, 12, H, W) in [-1, 1] -> h (B, latent_channels, H/8, W/8), one slice per map."""
        self._load_deferred()
        c = self.config.in_channels
        return torch.cat([conv(enc(maps[:, c * i:c * (i + 1)]))
                          for i, (enc, conv) in enumerate(zip(self.encoders, self.quant_convs))], dim=1)

    def quantize(self, h: torch.Tensor):
        """-> (quantized latent like h, summed codebook loss, indices (4, B*h*w))."""
        self._load_deferred()
        parts, losses, indices = [], [], []
        for part, codebook in zip(self.config.latent_slices, self.codebooks):
            zq, loss, idx = codebook(h[:, part])
            parts.append(zq)
            losses.append(loss)
            indices.append(idx)
        return torch.cat(parts, dim=1), torch.stack(losses).sum(), torch.stack(indices)

    def encode(self, maps: torch.Tensor) -> torch.Tensor:
        """maps (B, 12, H, W) -> the quantized latent (B, 12, H/8, W/8) the diffusion model samples."""
        return self.quantize(self.pre_quant(maps))[0]

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """latent (B, 12, h, w) -> maps (B, 12, 8h, 8w); no re-quantization, no clamp (as official)."""
        return self.decoder(self.post_quant_conv(latent))

    def decode_circular_pad(self, latent: torch.Tensor, pad: int = 7) -> torch.Tensor:
        """The official app's tiling: pad the latent circularly, decode, crop the centre back."""
        maps = self.decode(F.pad(latent, (pad,) * 4, mode="circular"))
        f = maps.shape[-1] // (latent.shape[-1] + 2 * pad)
        return maps[..., pad * f:maps.shape[-2] - pad * f, pad * f:maps.shape[-1] - pad * f]

    def forward(self, maps: torch.Tensor):
        zq, codebook_loss, indices = self.quantize(self.pre_quant(maps))
        return self.decode(zq), codebook_loss, indices
