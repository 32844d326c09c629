"""A photo as the diffuse map of a material: the source maps its inpainting starts from, and the
seam treatment that makes a photo tile.

A photo material keeps the photo as its diffuse (albedo) map and samples the normal, roughness and
specular maps around it, as the paper's map-level editing regenerates chosen maps of a material:
the other maps' latents start from noise, the diffuse latent is the photo's at every step.

Tileable photos: the photo is rolled by half its size, so its edges meet in a cross through the
middle, far from the photo's content at the new edges (which were its centre, and so wrap onto
each other seamlessly). The diffuse map is regenerated in a band along that cross only, with
wrap-around sampling, and rolled back: the photo is kept exactly outside the band near its edges,
and tiles.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..maps import MaterialMaps

SEAM_BAND = 1 / 16  # half-width of the regenerated band along a tileable photo's seams, of its side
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


def photo_source(photo: np.ndarray, tileable: bool) -> MaterialMaps:
    """The maps an inpainting of a photo material starts from; the photo rolled when it will tile."""
    size = photo.shape[0]
    diffuse = roll_half(photo) if tileable else photo
    full = lambda value, channels: np.full((size, size, channels), value, np.float32)  # noqa: E731
    return MaterialMaps(diffuse=diffuse, normal=full(FLAT_NORMAL, 3), roughness=full(MID_ROUGHNESS, 1),
                        specular=full(DIELECTRIC_SPECULAR, 3))


def seam_half_width(size: int, feather: int) -> int:
    """Pixels each side of a seam that are regenerated: wide enough for the blend ramp (`feather`)
    to reach the generated pixels well before the seam."""
    return max(2 * feather, round(size * SEAM_BAND))


def seam_band(size: int, feather: int) -> np.ndarray:
    """(size, size) float32, 1 on the cross through the middle where a rolled photo's edges meet."""
    half = seam_half_width(size, feather)
    band = np.zeros((size, size), np.float32)
    band[size // 2 - half:size // 2 + half] = 1
    band[:, size // 2 - half:size // 2 + half] = 1
    return band


def roll_half(image: np.ndarray, back: bool = False) -> np.ndarray:
    size = image.shape[0]
    shift = -(size // 2) if back else size // 2
    return np.roll(image, (shift, shift), axis=(0, 1))


def unroll(maps: MaterialMaps) -> MaterialMaps:
    return MaterialMaps(**{name: roll_half(arr, back=True) for name, arr in maps.items()})
