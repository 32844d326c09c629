"""The VQ's convolutional encoder and decoder (taming-transformers' LDM autoencoder: Esser et al.
2021, "Taming Transformers for High-Resolution Image Synthesis"), named as diffusers' vae
`Encoder` and `Decoder`, so the converted official weights load unchanged.

    Encoder: conv_in -> down blocks (resnets, then a stride-2 conv but the last) -> mid (resnet,
             [attention], resnet) -> GroupNorm, SiLU, conv_out          (B, in, H, W) -> (B, z, H/f, W/f)
    Decoder: conv_in -> mid -> up blocks (resnets, then nearest 2x + conv but the last) -> GroupNorm,
             SiLU, conv_out                                           (B, z, h, w) -> (B, out, f h, f w)
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import Attention, Downsample2D, ResnetBlock2D, Upsample2D

EPS = 1e-6


class EncoderBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, layers: int, groups: int, downsample: bool):
        super().__init__()
        self.resnets = nn.ModuleList(ResnetBlock2D(in_ch if i == 0 else out_ch, out_ch, None, groups, EPS)
                                     for i in range(layers))
        self.downsamplers = nn.ModuleList([Downsample2D(out_ch, padding=0)]) if downsample else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for module in [*self.resnets, *(self.downsamplers or ())]:
            x = module(x)
        return x


class DecoderBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, layers: int, groups: int, upsample: bool):
        super().__init__()
        self.resnets = nn.ModuleList(ResnetBlock2D(in_ch if i == 0 else out_ch, out_ch, None, groups, EPS)
                                     for i in range(layers))
        self.upsamplers = nn.ModuleList([Upsample2D(out_ch)]) if upsample else None

    def forward(self, x: torch.Tensor, temb=None) -> torch.Tensor:
        for module in [*self.resnets, *(self.upsamplers or ())]:
            x = module(x)
        return x


class MidBlock(nn.Module):
    """resnet, single-head spatial self-attention (when `attention`), resnet."""

    def __init__(self, ch: int, groups: int, attention: bool):
        super().__init__()
        first = ResnetBlock2D(ch, ch, None, groups, EPS)  # built in diffusers' order: a seed gives its weights
        attend = Attention(ch, 1, ch, bias=True, groups=groups, eps=EPS) if attention else None
        self.attentions = nn.ModuleList([attend])
        self.resnets = nn.ModuleList([first, ResnetBlock2D(ch, ch, None, groups, EPS)])

    def forward(self, x: torch.Tensor, temb=None) -> torch.Tensor:
        x = self.resnets[0](x)
        if self.attentions[0] is not None:
            x = self.attentions[0](x)
        return self.resnets[1](x)


class Encoder(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, block_out_channels, layers_per_block: int,
                 norm_num_groups: int, mid_block_add_attention: bool):
        super().__init__()
        ch, last = list(block_out_channels), len(block_out_channels) - 1
        self.conv_in = nn.Conv2d(in_channels, ch[0], 3, padding=1)
        self.down_blocks = nn.ModuleList(EncoderBlock(ch[max(i - 1, 0)], ch[i], layers_per_block, norm_num_groups,
                                                      downsample=i < last) for i in range(len(ch)))
        self.mid_block = MidBlock(ch[-1], norm_num_groups, mid_block_add_attention)
        self.conv_norm_out = nn.GroupNorm(norm_num_groups, ch[-1], eps=EPS)
        self.conv_act = nn.SiLU()
        self.conv_out = nn.Conv2d(ch[-1], out_channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv_in(x)
        for block in self.down_blocks:
            x = block(x)
        return self.conv_out(self.conv_act(self.conv_norm_out(self.mid_block(x))))


class Decoder(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, block_out_channels, layers_per_block: int,
                 norm_num_groups: int, mid_block_add_attention: bool):
        super().__init__()
        ch = list(reversed(block_out_channels))
        self.conv_in = nn.Conv2d(in_channels, ch[0], 3, padding=1)
        self.mid_block = MidBlock(ch[0], norm_num_groups, mid_block_add_attention)
        self.up_blocks = nn.ModuleList(DecoderBlock(ch[max(i - 1, 0)], ch[i], layers_per_block + 1, norm_num_groups,
                                                    upsample=i < len(ch) - 1) for i in range(len(ch)))
        self.conv_norm_out = nn.GroupNorm(norm_num_groups, ch[-1], eps=EPS)
        self.conv_act = nn.SiLU()
        self.conv_out = nn.Conv2d(ch[-1], out_channels, 3, padding=1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.mid_block(self.conv_in(z))
        for block in self.up_blocks:
            x = block(x)
        return self.conv_out(self.conv_act(self.conv_norm_out(x)))
