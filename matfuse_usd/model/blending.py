"""Regenerated pixels blended into the kept ones across a mask's edge, the kept ones left exact.

An edit's regenerated region is decoded from the latent, its kept surroundings are the source's own
pixels: along the mask's edge the two differ in tone (a hard, straight seam). As Poisson image
editing does (Perez, Gangnet & Blake 2003, "Poisson Image Editing"), the regenerated pixels keep
their own detail and take on a smooth offset that makes them meet the kept pixels at the edge: the
difference along the edge, filled smoothly into the region. Unlike Poisson cloning the offset fades
out over a band inside the region, which therefore keeps the colour it was asked for. The fill is pull-push interpolation
(Gortler et al. 1996, "The Lumigraph": averaged down a pyramid where known, then filled back up
where not), a close stand-in for the Laplace membrane that costs a few image pyramids.
"""

from __future__ import annotations

import numpy as np

from ..imaging_libraries import cv2
from ..maps import MaterialMaps, unit_normals

FEATHER_PX = 8  # width of the blend ramp inside an edit mask's border
EDGE_BAND_PX = 2  # kept pixels along the edge whose difference the offset matches
FADE_SHARE = 1 / 8  # of the map's side: how far into the region the offset fades out (32 px at 256^2)


def composite(generated: MaterialMaps, source: MaterialMaps, regenerated: dict[str, np.ndarray],
              tileable: bool) -> MaterialMaps:
    """An edit's maps: kept maps and pixels the source's exactly; regenerated pixels take on the
    offset that meets the kept ones along the mask's edge (`edge_offset`) and ramp in over
    FEATHER_PX inside their region's border, so no seam shows. `regenerated`: {map: (H, W), 1 =
    regenerated} of the maps sampled."""
    out = {}
    for name, src in source.items():
        if name not in regenerated:
            out[name] = src
            continue
        region = regenerated[name]
        inside = cv2.distanceTransform((region > 0).astype(np.uint8), cv2.DIST_L2, 5)
        alpha = np.clip(inside / FEATHER_PX, 0.0, 1.0)[..., None].astype(np.float32)
        made = getattr(generated, name)
        if region.all():  # the whole map: no border to ramp in from
            alpha = np.ones_like(alpha)
        else:
            made = made + edge_offset(made, src, region, tileable) * (region[..., None] > 0)
            if name == "normal":  # unit vectors again (the kept ones are the source's as they are)
                made = unit_normals(made)
        out[name] = src * (1 - alpha) + made * alpha
    return MaterialMaps(**out)


def edge_offset(generated: np.ndarray, source: np.ndarray, region: np.ndarray, wrap: bool) -> np.ndarray:
    """(H, W, C) offset to add to `generated` inside `region` ((H, W), 1 = regenerated): the
    source - generated difference on the kept pixels along the region's edge, filled smoothly into
    the region (zero where there is no edge: a region of everything or nothing)."""
    inside = region > 0.5
    if inside.all() or not inside.any():
        return np.zeros_like(generated)
    kept = (~inside).astype(np.uint8)
    pad = EDGE_BAND_PX + 1
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REFLECT
    distance = cv2.distanceTransform(cv2.copyMakeBorder(kept, pad, pad, pad, pad, border), cv2.DIST_L2, 5)
    band = (distance[pad:-pad, pad:-pad] <= EDGE_BAND_PX) & ~inside  # kept pixels next to the region
    weights = band.astype(np.float32)
    offset = _pull_push((source - generated) * weights[..., None], weights)
    # The offset fades out inside the region, so the region keeps what it was asked to become (a new
    # colour) away from the edge, reached over a band instead of at a line.
    reach = max(FADE_SHARE * min(region.shape), 1.0)
    depth = cv2.distanceTransform(cv2.copyMakeBorder(inside.astype(np.uint8), pad, pad, pad, pad, border),
                                  cv2.DIST_L2, 5)[pad:-pad, pad:-pad]
    return offset * np.clip(1 - depth / reach, 0, 1)[..., None]


def _pull_push(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(H, W, C) weighted sums of values known where `weights` (H, W) > 0 -> the values, filled
    everywhere: each level of a pyramid
    holds the weighted mean of the known values below it; going back up, a pixel keeps its own
    share of known value and takes the rest from the coarser level."""
    if min(values.shape[:2]) <= 2 or weights.max() <= 0:
        total = weights.sum()
        mean = (values.reshape(-1, values.shape[2]).sum(0) / total) if total > 0 else 0.0
        return np.broadcast_to(np.float32(mean), values.shape).astype(np.float32)
    h, w = weights.shape
    down = lambda a: cv2.resize(a, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)  # noqa: E731
    coarse_w = down(weights)
    coarse_v = down(values).reshape(coarse_w.shape + (values.shape[2],))
    filled = _pull_push(coarse_v, coarse_w)  # (h/2, w/2, C): weighted sums, normalised within
    up = cv2.resize(filled, (w, h), interpolation=cv2.INTER_LINEAR).reshape(values.shape)
    known = np.clip(weights * 4, 0, 1)[..., None]  # a fully known pixel keeps its own value
    own = values / np.maximum(weights, 1e-6)[..., None]
    return (known * own + (1 - known) * up).astype(np.float32)
