"""Measures the lab's figures share: RMSE, blurs, the preview render, the VQ round trip, palette
delta E and edge F1."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from skimage.color import deltaE_cie76, rgb2lab

from matfuse_usd.maps import MAP_NAMES, MaterialMaps
from matfuse_usd.palette_sketch import extract_palette
from matfuse_usd.render.svbrdf import preview_lighting, render


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur with wrap-around borders (the maps tile), via scipy."""
    from scipy.ndimage import gaussian_filter
    return gaussian_filter(img, sigma=(sigma, sigma, 0), mode="wrap")


def blur_maps(maps: MaterialMaps, sigma: float) -> MaterialMaps:
    if sigma == 0:
        return maps
    return MaterialMaps(**{name: blur(getattr(maps, name), sigma) for name in MAP_NAMES})


def preview_render(maps: MaterialMaps) -> np.ndarray:
    light, view, power = preview_lighting()
    return render(torch.from_numpy(maps.to_packed())[None], light, view, power, ambient=0.05)[0].permute(1, 2, 0).numpy()


@torch.no_grad()
def round_trip(vq, maps: MaterialMaps) -> MaterialMaps:
    param = next(vq.parameters())
    packed = torch.from_numpy(maps.to_packed())[None].to(param)
    return MaterialMaps.from_packed(vq(packed)[0][0].clamp(-1, 1).float().cpu())


def palette_delta_e(target: np.ndarray, image: np.ndarray) -> float:
    """Mean CIE76 delta E between `target` colours and the image's extracted palette (Hungarian matching)."""
    found = extract_palette(image, colours=len(target))
    if len(found) < len(target):
        found = found[np.arange(len(target)) % len(found)]
    cost = deltaE_cie76(rgb2lab(np.asarray(target, np.float32)[:, None])[:, None, 0],
                        rgb2lab(found[None].astype(np.float32))[0][None])
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].mean())


def edge_f1(sketch: np.ndarray, edges: np.ndarray, tolerance: int = 2) -> float:
    """F1 of edge pixels, a match being within `tolerance` px."""
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tolerance + 1, 2 * tolerance + 1))
    s, e = sketch > 0.5, edges > 0.5
    if not s.any() or not e.any():
        return 0.0
    precision = (e & cv2.dilate(s.astype(np.uint8), kernel).astype(bool)).sum() / e.sum()
    recall = (s & cv2.dilate(e.astype(np.uint8), kernel).astype(bool)).sum() / s.sum()
    return float(2 * precision * recall / max(precision + recall, 1e-9))


def at_size(maps: MaterialMaps, size: int) -> MaterialMaps:
    if maps.resolution == (size, size):
        return maps
    interpolation = cv2.INTER_AREA if max(maps.resolution) > size else cv2.INTER_CUBIC
    return maps.replace(**{name: cv2.resize(image, (size, size), interpolation=interpolation)
                           for name, image in maps.items()})
