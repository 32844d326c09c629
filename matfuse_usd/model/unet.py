"""The diffusion UNet: LDM's openaimodel UNet (Rombach et al. 2022), laid out and named as
diffusers' UNet2DConditionModel with CrossAttn/plain down and up blocks, the layout the official
checkpoint converts to, so its weights (and ours) load unchanged.

    x (B, in, h, w) -> conv_in -> down blocks (each: resnets [+ transformers], a stride-2 conv but
    the last) -> mid (resnet, transformer, resnet) -> up blocks (each: resnets on the skip
    concatenated [+ transformers], nearest 2x + conv but the last) -> GroupNorm, SiLU, conv_out
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .config import UNetConfig
from .layers import Downsample2D, ResnetBlock2D, TimestepEmbedding, Transformer2DModel, Upsample2D, timestep_embedding

GROUPS, EPS = 32, 1e-5


@dataclass
class UNetOutput:
    sample: torch.Tensor  # (B, out, h, w)


def _layers(widths: list[int], out_ch: int, temb: int, heads: int | None, context_dim: int, depth: int):
    """One level's resnets (one per input width) and, with `heads`, a transformer after each; built
    interleaved, in diffusers' order, so that a seed gives its initial weights."""
    resnets, attentions = [], []
    for width in widths:
        resnets.append(ResnetBlock2D(width, out_ch, temb, GROUPS, EPS))
        if heads:
            attentions.append(Transformer2DModel(out_ch, heads, context_dim, depth, GROUPS))
    return nn.ModuleList(resnets), nn.ModuleList(attentions) if heads else None


class DownBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, temb: int, layers: int, heads: int | None, context_dim: int,
                 depth: int, downsample: bool):
        super().__init__()
        widths = [in_ch] + [out_ch] * (layers - 1)
        self.resnets, self.attentions = _layers(widths, out_ch, temb, heads, context_dim, depth)
        self.downsamplers = nn.ModuleList([Downsample2D(out_ch)]) if downsample else None

    def forward(self, hidden_states, temb, encoder_hidden_states=None):
        """-> (output, the skips: each layer's output and the downsampler's)."""
        skips = []
        for i, resnet in enumerate(self.resnets):
            hidden_states = resnet(hidden_states, temb)
            if self.attentions is not None:
                hidden_states = self.attentions[i](hidden_states, encoder_hidden_states)
            skips.append(hidden_states)
        for down in self.downsamplers or ():
            hidden_states = down(hidden_states)
            skips.append(hidden_states)
        return hidden_states, tuple(skips)


class UpBlock(nn.Module):
    def __init__(self, in_ch: int, prev_ch: int, out_ch: int, temb: int, layers: int, heads: int | None,
                 context_dim: int, depth: int, upsample: bool):
        super().__init__()
        # Layer i takes the previous layer's output (the block below's, first) beside one skip:
        # the last skip comes from the down block before this level, the others from this level.
        widths = [(prev_ch if i == 0 else out_ch) + (in_ch if i == layers - 1 else out_ch) for i in range(layers)]
        self.resnets, self.attentions = _layers(widths, out_ch, temb, heads, context_dim, depth)
        self.upsamplers = nn.ModuleList([Upsample2D(out_ch)]) if upsample else None

    def forward(self, hidden_states, temb, res_hidden_states_tuple, encoder_hidden_states=None, upsample_size=None):
        skips = list(res_hidden_states_tuple)
        for i, resnet in enumerate(self.resnets):
            hidden_states = resnet(torch.cat([hidden_states, skips.pop()], dim=1), temb)
            if self.attentions is not None:
                hidden_states = self.attentions[i](hidden_states, encoder_hidden_states)
        for up in self.upsamplers or ():
            hidden_states = up(hidden_states, upsample_size)
        return hidden_states


class MidBlock(nn.Module):
    def __init__(self, ch: int, temb: int, heads: int, context_dim: int, depth: int):
        super().__init__()
        first = ResnetBlock2D(ch, ch, temb, GROUPS, EPS)
        self.attentions = nn.ModuleList([Transformer2DModel(ch, heads, context_dim, depth, GROUPS)])
        self.resnets = nn.ModuleList([first, ResnetBlock2D(ch, ch, temb, GROUPS, EPS)])

    def forward(self, hidden_states, temb, encoder_hidden_states=None):
        hidden_states = self.resnets[0](hidden_states, temb)
        hidden_states = self.attentions[0](hidden_states, encoder_hidden_states)
        return self.resnets[1](hidden_states, temb)


class UNet(nn.Module):
    """`class_labels` (B,), for a UNet with `density_condition`, are embedded as timesteps and added
    to the timestep's embedding (diffusers' class_embed_type "timestep")."""

    def __init__(self, config: UNetConfig):
        super().__init__()
        channels, attn, heads = config.block_out_channels, config.attention_levels, config.heads
        layers, depth, ctx = config.num_res_blocks, config.transformer_depth, config.context_dim
        temb = channels[0] * 4
        self.conv_in = nn.Conv2d(config.in_channels, channels[0], 3, padding=1)
        self.time_embedding = TimestepEmbedding(channels[0], temb)
        self.class_embedding = TimestepEmbedding(channels[0], temb) if config.density_condition else None
        last = len(channels) - 1
        self.down_blocks = nn.ModuleList(
            DownBlock(channels[max(i - 1, 0)], channels[i], temb, layers, heads[i] if attn[i] else None, ctx, depth,
                      downsample=i < last) for i in range(len(channels)))
        self.mid_block = MidBlock(channels[-1], temb, heads[-1], ctx, depth)
        self.up_blocks = nn.ModuleList(
            UpBlock(channels[max(i - 1, 0)], channels[min(i + 1, last)], channels[i], temb, layers + 1,
                    heads[i] if attn[i] else None, ctx, depth, upsample=i > 0) for i in reversed(range(len(channels))))
        self.conv_norm_out = nn.GroupNorm(GROUPS, channels[0], eps=EPS)
        self.conv_act = nn.SiLU()
        self.conv_out = nn.Conv2d(channels[0], config.out_channels, 3, padding=1)

    def get_time_embed(self, sample: torch.Tensor, timestep) -> torch.Tensor:
        """timestep (a number, 0-d or (B,)) -> (B, C0) its sinusoidal features, in sample's dtype."""
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.reshape(-1).expand(sample.shape[0]) if t.numel() == 1 else t
        return timestep_embedding(t, self.conv_in.out_channels).to(sample.dtype)

    def get_class_embed(self, sample: torch.Tensor, class_labels: torch.Tensor) -> torch.Tensor:
        features = timestep_embedding(class_labels, self.conv_in.out_channels).to(sample.dtype)
        return self.class_embedding(features).to(sample.dtype)

    def embedding(self, sample: torch.Tensor, timestep, class_labels=None) -> torch.Tensor:
        """-> (B, 4 C0) what every resnet adds: the timestep's embedding (plus the label's)."""
        emb = self.time_embedding(self.get_time_embed(sample, timestep))
        if self.class_embedding is not None:
            if class_labels is None:
                raise ValueError("this UNet has a density condition: class_labels are required")
            emb = emb + self.get_class_embed(sample, class_labels)
        return emb

    def forward(self, sample: torch.Tensor, timestep, encoder_hidden_states: torch.Tensor,
                class_labels: torch.Tensor | None = None) -> UNetOutput:
        """sample (B, in, h, w), timestep, encoder_hidden_states (B, L, context_dim) -> .sample."""
        emb = self.embedding(sample, timestep, class_labels)
        h = self.conv_in(sample)
        skips = [h]
        for block in self.down_blocks:
            h, block_skips = block(h, emb, encoder_hidden_states)
            skips.extend(block_skips)
        h = self.mid_block(h, emb, encoder_hidden_states)
        for block in self.up_blocks:
            block_skips, skips = skips[-len(block.resnets):], skips[:-len(block.resnets)]
            # Nearest 2x to the next skip's size: odd latent sizes round as the encoder's convs did.
            size = skips[-1].shape[2:] if skips and block.upsamplers else None
            h = block(h, emb, block_skips, encoder_hidden_states, size)
        return UNetOutput(self.conv_out(self.conv_act(self.conv_norm_out(h))))
