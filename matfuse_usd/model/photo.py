"""A photo as the diffuse map of a material: the source maps its inpainting starts from.

A photo material keeps the photo as its diffuse (albedo) map and samples the normal, roughness and
specular maps around it, as the paper's map-level editing regenerates chosen maps of a material:
the other maps' latents start from noise, the diffuse latent is the photo's at every step. A
tileable photo is first made seamless with its own pixels (model/quilting.py), at its own size, so
the maps generated around it (with wrap-around sampling) stay registered with it.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..maps import MaterialMaps
from .quilting import make_seamless

FLAT_NORMAL = (0.5, 0.5, 1.0)  # placeholders for the generated maps: their latents are sampled anyway
MID_ROUGHNESS = 0.5
DIELECTRIC_SPECULAR = 0.239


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
