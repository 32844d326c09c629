"""A batched, differentiable SVBRDF renderer in torch (Deschaintre et al. 2018, "Single-Image
SVBRDF Capture with a Rendering-Aware Deep Network").

Cook-Torrance: GGX distribution (alpha = roughness^2), Schlick Fresnel with the specular map as
F0, Smith-Schlick geometry (k = alpha / 2), plus Lambert diffuse weighted by (1 - specular).
The material is a flat square [-1, 1]^2 at z = 0 seen from above; positions are in that frame.
Maps are decoded to linear with ^2.2, as the paper's code does; renders are re-encoded with 1/2.2.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

GAMMA = 2.2


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v * torch.rsqrt((v * v).sum(1, keepdim=True).clamp(min=1e-12))


def _unpack(maps: torch.Tensor):
    """maps (B, 12, H, W) in [-1, 1] -> linear diffuse, unit normal, roughness, linear specular."""
    x = (maps.clamp(-1, 1) + 1) / 2
    diffuse = x[:, 0:3].clamp(min=1e-6) ** GAMMA
    normal = _unit(maps[:, 3:6])
    roughness = x[:, 6:9].mean(dim=1, keepdim=True).clamp(min=0.02)
    specular = x[:, 9:12].clamp(min=1e-6) ** GAMMA
    return diffuse, normal, roughness, specular


def _surface_points(h: int, w: int, device, dtype) -> torch.Tensor:
    """(1, 3, H, W) texel centres on the [-1, 1]^2 plane; +Y up (row 0 is the top)."""
    ys = torch.linspace(1 - 1 / h, -1 + 1 / h, h, device=device, dtype=dtype)
    xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w, device=device, dtype=dtype)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy, torch.zeros_like(gx)])[None]


def render(maps: torch.Tensor, light: torch.Tensor, view: torch.Tensor, intensity: torch.Tensor | float = 3.0,
           ambient: float = 0.0) -> torch.Tensor:
    """maps (B, 12, H, W); light, view (B, 3) point positions -> sRGB-encoded render (B, 3, H, W) in [0, 1]."""
    diffuse, n, rough, ks = _unpack(maps)
    b, _, h, w = maps.shape
    p = _surface_points(h, w, maps.device, maps.dtype)
    to_light = light.view(b, 3, 1, 1) - p
    dist2 = (to_light ** 2).sum(1, keepdim=True)
    l = _unit(to_light)
    v = _unit(view.view(b, 3, 1, 1) - p)
    hv = _unit(l + v)
    n_l = (n * l).sum(1, keepdim=True).clamp(min=0)
    n_v = (n * v).sum(1, keepdim=True).clamp(min=1e-4)
    n_h = (n * hv).sum(1, keepdim=True).clamp(min=0)
    v_h = (v * hv).sum(1, keepdim=True).clamp(min=0)

    alpha = rough ** 2
    a2 = alpha ** 2
    distribution = a2 / (math.pi * ((n_h ** 2) * (a2 - 1) + 1) ** 2 + 1e-8)
    fresnel = ks + (1 - ks) * (1 - v_h) ** 5
    k = alpha / 2
    geometry = (n_l / (n_l * (1 - k) + k + 1e-8)) * (n_v / (n_v * (1 - k) + k))
    specular = distribution * fresnel * geometry / (4 * n_l * n_v + 1e-4)
    lambert = diffuse * (1 - ks) / math.pi

    intensity = torch.as_tensor(intensity, dtype=maps.dtype, device=maps.device).reshape(-1, 1, 1, 1)
    radiance = (lambert + specular) * n_l * intensity / dist2 + ambient * diffuse
    return radiance.clamp(1e-6, 1) ** (1 / GAMMA)  # the lower clamp keeps the gradient finite at 0


def _hemisphere(n: int, generator: torch.Generator | None, min_z: float = 0.3) -> torch.Tensor:
    """(n, 3) random unit directions with z >= min_z (cosine-ish spread over the upper hemisphere)."""
    phi = torch.rand(n, generator=generator) * 2 * math.pi
    z = min_z + (1 - min_z) * torch.rand(n, generator=generator)
    r = (1 - z ** 2).sqrt()
    return torch.stack([r * phi.cos(), r * phi.sin(), z], dim=1)


def sample_lighting(n: int, generator: torch.Generator | None = None, specular: bool = False):
    """Deschaintre et al.'s two configurations -> (light (n, 3), view (n, 3), intensity (n,)).

    Diffuse: light and view from independent directions, far from the surface.
    Specular: the light mirrored around the view and close to the surface, so the highlight lands on it.
    """
    view = _hemisphere(n, generator) * (2.0 + 2.0 * torch.rand(n, 1, generator=generator))
    if specular:
        mirrored = view * torch.tensor([-1.0, -1.0, 1.0])
        light = F.normalize(mirrored, dim=1) * (1.0 + 1.0 * torch.rand(n, 1, generator=generator))
        light[:, :2] += 0.3 * (torch.rand(n, 2, generator=generator) * 2 - 1)
    else:
        light = _hemisphere(n, generator) * (2.0 + 2.0 * torch.rand(n, 1, generator=generator))
    intensity = (light ** 2).sum(1) * (0.7 + 0.6 * torch.rand(n, generator=generator))  # ~unit irradiance
    return light, view, intensity


def preview_lighting(n: int = 1):
    """A fixed head-on view with a light up and to the left: what previews and contact sheets use."""
    view = torch.tensor([[0.0, 0.0, 2.5]]).repeat(n, 1)
    light = torch.tensor([[-1.2, 1.4, 2.2]]).repeat(n, 1)
    return light, view, (light ** 2).sum(1) * 1.1


def render_maps(maps: torch.Tensor, generator: torch.Generator | None = None, count: int = 2) -> torch.Tensor:
    """`count` renders per material, half diffuse and half specular configurations: (B, count, 3, H, W)."""
    out = []
    for i in range(count):
        light, view, intensity = sample_lighting(maps.shape[0], generator, specular=bool(i % 2))
        out.append(render(maps, light.to(maps), view.to(maps), intensity.to(maps)))
    return torch.stack(out, dim=1)
