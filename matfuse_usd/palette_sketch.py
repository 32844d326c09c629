"""Condition preprocessing shared by generation and the dataset code: palettes and sketches.

Palette extraction follows the MatFuse paper: count the image's colours, merge those closer
than a CIE76 distance in Lab, keep the most frequent five. Sketches are Canny edges.
"""

from __future__ import annotations

import numpy as np

from .imaging_libraries import cv2

PALETTE_SIZE = 5


def extract_palette(image: np.ndarray, colours: int = PALETTE_SIZE, threshold: float = 10.0,
                    levels: int = 32) -> np.ndarray:
    """(H, W, 3) sRGB in [0, 1] -> (n <= colours, 3) sRGB, most frequent first.

    Colours are first counted on a `levels`-per-channel grid; a colour within `threshold`
    (CIE76 delta E) of a more frequent cluster joins it, moving the cluster's mean.
    """
    from skimage.color import deltaE_cie76, rgb2lab  # with scipy, 0.5 s of a command that needs no palette

    rgb = np.clip(np.asarray(image, dtype=np.float32)[..., :3], 0, 1).reshape(-1, 3)
    binned = np.minimum((rgb * levels).astype(np.int32), levels - 1)
    keys, inverse, counts = np.unique(binned[:, 0] * levels * levels + binned[:, 1] * levels + binned[:, 2],
                                      return_inverse=True, return_counts=True)
    means = np.zeros((len(keys), 3))
    np.add.at(means, inverse.ravel(), rgb)
    means /= counts[:, None]
    order = np.argsort(-counts, kind="stable")
    lab = rgb2lab(means[order][None])[0]
    centres_lab, centres_rgb, weights = [], [], []
    for lab_c, rgb_c, n in zip(lab, means[order], counts[order]):
        if centres_lab:
            d = deltaE_cie76(np.asarray(centres_lab), lab_c[None])
            j = int(np.argmin(d))
            if d[j] < threshold:
                total = weights[j] + n
                centres_rgb[j] = (centres_rgb[j] * weights[j] + rgb_c * n) / total
                centres_lab[j] = (centres_lab[j] * weights[j] + lab_c * n) / total
                weights[j] = total
                continue
        centres_lab.append(lab_c.copy())
        centres_rgb.append(rgb_c.copy())
        weights.append(n)
    keep = np.argsort(-np.asarray(weights), kind="stable")[:colours]
    return np.asarray(centres_rgb, dtype=np.float32)[keep]


def pad_palette(palette, colours: int = PALETTE_SIZE) -> np.ndarray:
    """A palette of fewer colours repeats them cyclically (a two-colour palette still means those two)."""
    palette = np.asarray(palette, dtype=np.float32).reshape(-1, 3)
    if len(palette) == 0:
        return np.zeros((colours, 3), dtype=np.float32)
    return palette[np.arange(colours) % len(palette)]


def extract_sketch(image: np.ndarray, low: float | None = None, high: float | None = None) -> np.ndarray:
    """(H, W[, C]) in [0, 1] -> (H, W) binary float32 Canny edges (thresholds from the median if not given)."""
    img = np.asarray(image, dtype=np.float32)
    grey = img if img.ndim == 2 else (img[..., :3] @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
                                      if img.shape[2] >= 3 else img[..., 0])
    u8 = np.clip(grey * 255 + 0.5, 0, 255).astype(np.uint8)
    if low is None or high is None:
        median = float(np.median(u8))
        low, high = max(0.0, 0.66 * median), min(255.0, 1.33 * median)
        if high - low < 10:
            low, high = 20.0, 60.0
    return (cv2.Canny(u8, low, high) > 0).astype(np.float32)


def binarize_sketch(image: np.ndarray, size: int) -> np.ndarray:
    """A user's sketch picture -> (size, size) binary float32 (lines white), resized as needed."""
    img = np.asarray(image, dtype=np.float32)
    grey = img if img.ndim == 2 else img[..., :3].mean(axis=2) if img.shape[2] >= 3 else img[..., 0]
    if grey.shape != (size, size):
        grey = cv2.resize(grey, (size, size), interpolation=cv2.INTER_AREA)
    return (grey > 0.5).astype(np.float32)
