"""VQ training losses: per-map L1, block colour L1, rendering loss, PatchGAN (hinge), optional VGG perceptual loss."""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from matfuse_usd.render.svbrdf import render, sample_lighting


def per_map_l1(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 of each map, summed over the four maps: (B, 12, H, W) -> scalar."""
    return sum((recon[:, 3 * i:3 * i + 3] - target[:, 3 * i:3 * i + 3]).abs().mean() for i in range(4))


def colour_l1(recon: torch.Tensor, target: torch.Tensor, cell: int = 8, map_index: int = 0) -> torch.Tensor:
    """L1 between one map (0 the diffuse, 3 the specular) averaged over cell x cell blocks (one
    latent cell at f = 8).

    Per-pixel L1 pulls a blurry reconstruction's colour only weakly (the signs of its pixel errors
    cancel around unreproduced detail), and the VQ learned to desaturate; this term sees the block
    colours alone."""
    part = slice(3 * map_index, 3 * map_index + 3)
    return (F.avg_pool2d(recon[:, part], cell) - F.avg_pool2d(target[:, part], cell)).abs().mean()


def rendering_loss(recon: torch.Tensor, target: torch.Tensor, generator: torch.Generator, count: int = 2):
    """MSE between renders of the reconstruction and of the target under the same random lights,
    half in Deschaintre et al.'s diffuse and half in their specular configuration."""
    loss = 0.0
    for i in range(count):
        light, view, power = sample_lighting(recon.shape[0], generator, specular=bool(i % 2))
        light, view, power = light.to(recon), view.to(recon), power.to(recon)
        loss = loss + F.mse_loss(render(recon.float(), light, view, power), render(target.float(), light, view, power))
    return loss / count


class PatchDiscriminator(nn.Module):
    """PatchGAN (Isola et al. 2017), n_layers 3; sees each 3-channel map on its own."""

    def __init__(self, ndf: int = 64, n_layers: int = 3):
        super().__init__()
        layers = [nn.Conv2d(3, ndf, 4, 2, 1), nn.LeakyReLU(0.2)]
        ch = ndf
        for i in range(1, n_layers + 1):
            out = ndf * min(2 ** i, 8)
            layers += [nn.Conv2d(ch, out, 4, 2 if i < n_layers else 1, 1, bias=False), nn.BatchNorm2d(out),
                       nn.LeakyReLU(0.2)]
            ch = out
        layers.append(nn.Conv2d(ch, 1, 4, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        b, _, h, w = maps.shape
        return self.net(maps.reshape(b * 4, 3, h, w))


def hinge_d_loss(real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
    return 0.5 * (F.relu(1 - real).mean() + F.relu(1 + fake).mean())


class VGGPerceptual(nn.Module):
    """Feature distance on VGG16 (torchvision's layout) from a local state dict the user gives."""

    CFG = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512)
    TAPS = (3, 8, 15, 22)  # relu1_2, relu2_2, relu3_3, relu4_3

    def __init__(self, weights: str | Path):
        super().__init__()
        layers, ch = [], 3
        for v in self.CFG:
            if v == "M":
                layers.append(nn.MaxPool2d(2))
            else:
                layers += [nn.Conv2d(ch, v, 3, padding=1), nn.ReLU()]
                ch = v
        self.features = nn.Sequential(*layers)
        state = torch.load(str(weights), map_location="cpu", weights_only=True)
        own = {k: v for k, v in state.items() if k.startswith("features.") and k[len("features."):] in
               self.features.state_dict()}
        self.features.load_state_dict({k[len("features."):]: v for k, v in own.items()})
        self.requires_grad_(False)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        b, _, h, w = recon.shape
        x = torch.cat([recon.reshape(b * 4, 3, h, w), target.reshape(b * 4, 3, h, w)])
        x = ((x + 1) / 2 - self.mean) / self.std
        loss = 0.0
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.TAPS:
                a, t = x.chunk(2)
                loss = loss + F.mse_loss(F.normalize(a, dim=1), F.normalize(t, dim=1))
            if i >= self.TAPS[-1]:
                break
        return loss
