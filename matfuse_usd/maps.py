"""`MaterialMaps`: the SVBRDF maps that cross every boundary of the package.

Conventions (see docs/DESIGN): arrays are float32 in [0, 1], H x W x C, one resolution.
diffuse and specular are sRGB-encoded RGB, normal is OpenGL tangent space (+Y up) encoded
as n * 0.5 + 0.5, roughness is one linear channel. The model's packed tensor is 12
channels in [-1, 1]: diffuse 0:3, normal 3:6, roughness 6:9 (repeated), specular 9:12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAP_NAMES = ("diffuse", "normal", "roughness", "specular")
MAP_CHANNELS = {"diffuse": 3, "normal": 3, "roughness": 1, "specular": 3}
# Where each map lives in the packed 12-channel model tensor.
PACKED_SLICES = {name: slice(3 * i, 3 * i + 3) for i, name in enumerate(MAP_NAMES)}

DIELECTRIC_F0 = 0.04  # reflectance of common dielectrics, the metallic workflow's fixed F0


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding."""
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB encoding."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


@dataclass(frozen=True)
class MaterialMaps:
    diffuse: np.ndarray  # (H, W, 3) sRGB
    normal: np.ndarray  # (H, W, 3) OpenGL tangent space, n * 0.5 + 0.5
    roughness: np.ndarray  # (H, W, 1) linear
    specular: np.ndarray  # (H, W, 3) sRGB

    def __post_init__(self):
        shape = None
        for name in MAP_NAMES:
            arr = np.asarray(getattr(self, name), dtype=np.float32)
            if arr.ndim == 2:
                arr = arr[..., None]
            if arr.ndim != 3:
                raise ValueError(f"{name} map must be H x W x C, got shape {arr.shape}")
            want = MAP_CHANNELS[name]
            if arr.shape[2] != want:
                if name == "roughness" and arr.shape[2] >= 3:
                    arr = arr[..., :1]  # a grey image stored as RGB
                elif arr.shape[2] == 1 and want == 3:
                    arr = np.repeat(arr, 3, axis=2)
                else:
                    raise ValueError(f"{name} map needs {want} channels, got {arr.shape[2]}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} map holds NaN or infinite values")
            if shape is None:
                shape = arr.shape[:2]
            elif arr.shape[:2] != shape:
                raise ValueError(f"{name} map is {arr.shape[1]}x{arr.shape[0]}, "
                                 f"the others are {shape[1]}x{shape[0]}: all maps need one resolution")
            object.__setattr__(self, name, np.ascontiguousarray(np.clip(arr, 0.0, 1.0)))

    @property
    def resolution(self) -> tuple[int, int]:
        """(height, width)."""
        return self.diffuse.shape[:2]

    def items(self):
        return ((name, getattr(self, name)) for name in MAP_NAMES)

    def replace(self, **maps) -> "MaterialMaps":
        return MaterialMaps(**{name: maps.get(name, arr) for name, arr in self.items()})

    def downsampled(self, size: int) -> "MaterialMaps":
        """At most `size` pixels a side, by area averaging (for display: a 4096^2 material in a
        contact sheet cell); normals renormalised. Smaller maps are returned as they are."""
        h, w = self.resolution
        if max(h, w) <= size:
            return self
        from .imaging_libraries import cv2  # the maps alone stay numpy: OpenCV only to shrink them
        shape = (max(1, round(w * size / max(h, w))), max(1, round(h * size / max(h, w))))
        small = {name: cv2.resize(arr, shape, interpolation=cv2.INTER_AREA) for name, arr in self.items()}
        n = small["normal"] * 2 - 1
        small["normal"] = n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-6) * 0.5 + 0.5
        return MaterialMaps(**small)

    # --- the model's packed tensor -------------------------------------------------------
    def to_packed(self) -> np.ndarray:
        """(12, H, W) float32 in [-1, 1], the order the model was trained on."""
        rough3 = np.repeat(self.roughness, 3, axis=2)
        hwc = np.concatenate([self.diffuse, self.normal, rough3, self.specular], axis=2)
        return np.ascontiguousarray(hwc.transpose(2, 0, 1) * 2.0 - 1.0, dtype=np.float32)

    @classmethod
    def from_packed(cls, packed) -> "MaterialMaps":
        """From a (12, H, W) array or tensor in [-1, 1]; roughness is the mean of its 3 channels."""
        packed = packed.detach().float().cpu().numpy() if hasattr(packed, "detach") else np.asarray(packed)
        if packed.ndim != 3 or packed.shape[0] != 12:
            raise ValueError(f"packed maps must be (12, H, W), got {packed.shape}")
        hwc = (packed.transpose(1, 2, 0).astype(np.float32) + 1.0) * 0.5
        return cls(diffuse=hwc[..., 0:3], normal=hwc[..., 3:6],
                   roughness=hwc[..., 6:9].mean(axis=2, keepdims=True), specular=hwc[..., 9:12])

    # --- metallic / roughness workflow ---------------------------------------------------
    def to_metallic_roughness(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(base colour sRGB (H,W,3), metallic (H,W,1), roughness (H,W,1)) for glTF-style consumers.

        Per texel, solves for the metallic value whose F0 mix (0.04 dielectric to base colour)
        and diffuse energy reproduce the specular workflow's brightness, as the glTF
        specular-glossiness to metallic-roughness conversion does.
        """
        diffuse = srgb_to_linear(self.diffuse)
        specular = srgb_to_linear(self.specular)
        one_minus_spec = 1.0 - specular.max(axis=2, keepdims=True)
        d = _perceived_brightness(diffuse)
        s = _perceived_brightness(specular)
        a = DIELECTRIC_F0
        b = d * one_minus_spec / (1.0 - a) + s - 2.0 * a
        c = a - s
        disc = np.maximum(b * b - 4.0 * a * c, 0.0)
        metallic = np.clip((-b + np.sqrt(disc)) / (2.0 * a), 0.0, 1.0)
        metallic = np.where(s < a, 0.0, metallic).astype(np.float32)

        from_diffuse = diffuse * one_minus_spec / (1.0 - a) / np.maximum(1.0 - metallic, 1e-4)
        from_specular = (specular - a * (1.0 - metallic)) / np.maximum(metallic, 1e-4)
        t = metallic ** 2
        base = np.clip(from_diffuse * (1.0 - t) + from_specular * t, 0.0, 1.0)
        return linear_to_srgb(base), metallic, self.roughness.copy()


def unit_normals(encoded: np.ndarray) -> np.ndarray:
    """(H, W, 3) encoded normals (n * 0.5 + 0.5) as encoded unit vectors facing out of the surface."""
    n = np.asarray(encoded, np.float32) * 2 - 1
    n[..., 2] = np.maximum(n[..., 2], 1e-3)  # tangent-space normals face out of the surface
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return n * 0.5 + 0.5


def _perceived_brightness(rgb: np.ndarray) -> np.ndarray:
    return np.sqrt(0.299 * rgb[..., :1] ** 2 + 0.587 * rgb[..., 1:2] ** 2 + 0.114 * rgb[..., 2:3] ** 2)
