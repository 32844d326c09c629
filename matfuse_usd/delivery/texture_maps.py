"""The texture files of one material: its maps resized, converted to the delivery's workflow and
normal convention. numpy arrays in, numpy arrays out; writing them is `textures.write_image`'s."""

from __future__ import annotations

import numpy as np

from ..imaging_libraries import cv2
from ..maps import MaterialMaps
from . import Delivery


def resized(maps: MaterialMaps, size: int, tileable: bool = True) -> MaterialMaps:
    """`size` x `size` maps: area averages when shrinking, bicubic when growing (across the wrap
    when tileable, so the result still tiles); normals stay unit length."""
    h, w = maps.resolution
    if (h, w) == (size, size):
        return maps
    out = {}
    for name, arr in maps.items():
        if size < min(h, w):
            small = cv2.resize(arr, (size, size), interpolation=cv2.INTER_AREA)
        else:
            pad = 2 if tileable else 0  # bicubic reads two texels either side
            border = cv2.BORDER_WRAP if tileable else cv2.BORDER_REPLICATE
            padded = cv2.copyMakeBorder(arr, pad, pad, pad, pad, border)
            scale_y, scale_x = size / h, size / w
            grown = cv2.resize(padded, None, fx=scale_x, fy=scale_y, interpolation=cv2.INTER_CUBIC)
            oy, ox = round(pad * scale_y), round(pad * scale_x)
            small = grown[oy:oy + size, ox:ox + size]
        out[name] = small if small.ndim == 3 else small[..., None]
    n = out["normal"] * 2 - 1
    out["normal"] = n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-6) * 0.5 + 0.5
    return MaterialMaps(**out)


def to_directx(normal: np.ndarray) -> np.ndarray:
    """OpenGL (+Y up) <-> DirectX (+Y down) tangent-space normals: the green channel flipped."""
    flipped = np.array(normal, np.float32, copy=True)
    flipped[..., 1] = 1.0 - flipped[..., 1]
    return flipped


def delivered_textures(maps: MaterialMaps, delivery: Delivery, tileable: bool = True) -> dict[str, np.ndarray]:
    """{texture name: (H, W, C) pixels} for `delivery.texture_names`: colour maps sRGB-encoded,
    the rest raw; `basecolor` and `metallic` from `MaterialMaps.to_metallic_roughness`."""
    if delivery.texture_size:
        maps = resized(maps, delivery.texture_size, tileable)
    textures = dict(maps.items())
    if delivery.normal_convention == "directx":
        textures["normal"] = to_directx(maps.normal)
    if "metallic" in delivery.texture_names:
        textures["basecolor"], textures["metallic"], _ = maps.to_metallic_roughness()
    return {name: textures[name] for name in delivery.texture_names}
