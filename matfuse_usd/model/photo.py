"""A photo as the diffuse map of a material, and the maps made around it.

A photo material keeps the photo as its diffuse (albedo) map. A tileable photo is first made
seamless with its own pixels (model/quilting.py), at its own size, so the maps made around it stay
registered with it. Those maps come one of two ways:

- `estimated_maps`: read from the photo by the map estimator (model/estimator.py), at the photo's
  own resolution, with no latent in between (the package's default where its estimator ships);
- `photo_source`: the source an inpainting starts from, as the paper's map-level editing
  regenerates chosen maps: the other maps' latents start from noise, the diffuse latent is the
  photo's at every step.
"""

from __future__ import annotations

import numpy as np

from ..imaging_libraries import cv2
from ..maps import MaterialMaps
from ..priors.maps import remap_roughness
from .estimator import MapEstimator, estimate
from .quilting import make_seamless

FLAT_NORMAL = (0.5, 0.5, 1.0)  # placeholders for the generated maps: their latents are sampled anyway
MID_ROUGHNESS = 0.5
DIELECTRIC_SPECULAR = 0.239  # sRGB of F0 0.047 (IOR 1.55): a dielectric's grey specular
METAL_THRESHOLD = 0.5  # estimated metalness above which a texel is bare metal (real scans are 0 or 1)


def fit_photo(photo: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) -> (size, size, 3): the photo itself when it is that size, else resampled (area
    average down, bicubic up)."""
    if photo.shape[:2] == (size, size):
        return photo
    shrink = photo.shape[0] > size
    resized = cv2.resize(photo, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)
    return np.clip(resized, 0.0, 1.0).astype(np.float32)


def photo_diffuse(photo: np.ndarray, size: int, tileable: bool) -> np.ndarray:
    """The diffuse map a photo material keeps, (size, size, 3): the photo, made seamless at its own
    size when it will tile, then fitted to `size`."""
    return fit_photo(make_seamless(photo) if tileable else photo, size)


def photo_source(photo: np.ndarray, size: int, tileable: bool) -> MaterialMaps:
    """The maps an inpainting of a photo material starts from, at `size`."""
    full = lambda value, channels: np.full((size, size, channels), value, np.float32)  # noqa: E731
    return MaterialMaps(diffuse=photo_diffuse(photo, size, tileable), normal=full(FLAT_NORMAL, 3),
                        roughness=full(MID_ROUGHNESS, 1), specular=full(DIELECTRIC_SPECULAR, 3))


def estimated_maps(estimator: MapEstimator, photo: np.ndarray, size: int, tileable: bool,
                   roughness_range: tuple[float, float] | None = None) -> MaterialMaps:
    """A photo material's maps, (size, size): the photo made seamless when it will tile, and what
    the estimator reads from it at the photo's own resolution (wrapping around when it tiles)."""
    kept = make_seamless(photo) if tileable else photo
    return material_of(kept, estimate(estimator, kept[..., :3], tileable), size, roughness_range)


def material_of(photo: np.ndarray, estimated: dict[str, np.ndarray], size: int | None,
                roughness_range: tuple[float, float] | None = None) -> MaterialMaps:
    """(size, size) maps of a photo and its estimates (model/estimator.py: estimate), both fitted to
    `size` (None: the photo's own, square or not). Bare metal (estimated metalness over METAL_THRESHOLD) reflects the photo's colour over a
    black diffuse, as the specular workflow has it; elsewhere the diffuse is the photo exactly and
    the specular a dielectric's grey. `roughness_range`: the finish the prompt names
    (priors/maps.py: remap_roughness), else the estimate as it is."""
    fit = (lambda a: a) if size is None else (lambda a: fit_photo(a, size).reshape(size, size, -1))  # noqa: E731
    diffuse = fit(photo[..., :3])
    normal = fit(estimated["normal"] * 0.5 + 0.5) * 2 - 1
    normal /= np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-6)
    roughness, metal = fit(estimated["roughness"]), fit(estimated["metalness"])
    if roughness_range is not None:
        roughness = remap_roughness(roughness, *roughness_range)
    bare = metal > METAL_THRESHOLD  # (size, size, 1)
    return MaterialMaps(diffuse=np.where(bare, 0.0, diffuse), normal=normal * 0.5 + 0.5, roughness=roughness,
                        specular=np.where(bare, diffuse, np.float32(DIELECTRIC_SPECULAR)))
