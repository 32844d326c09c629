"""Regenerated pixels blended into the kept ones across a mask's edge, the kept ones left exact.

An edit's regenerated region is decoded from the latent, its kept surroundings are the source's own
pixels: along the mask's edge the two differ in tone (a hard, straight seam). As Poisson image
editing does (Perez, Gangnet & Blake 2003, "Poisson Image Editing"), the regenerated pixels keep
their own detail and take on a smooth offset that makes them meet the kept pixels at the edge: the
difference along the edge, filled smoothly into the region. Unlike Poisson cloning the offset fades
out over a band inside the region, which therefore keeps the colour it was asked for. The fill is pull-push interpolation
(Gortler et al. 1996, "The Lumigraph": averaged down a pyramid where known, then filled back up
where not), a close stand-in for the Laplace membrane that costs a few image pyramids. The two
then meet over a band whose front is ragged, not a line: a height blend, the new material taking
the source's cracks first (`height_ramp`), across the wrap edge of a tileable map too.
"""

from __future__ import annotations

import numpy as np

from ..imaging_libraries import cv2
from ..maps import MaterialMaps, unit_normals

FEATHER_PX = 8  # the blend band inside an edit mask's border is at least this wide
BAND_SHARE = 3 / 32  # of the map's side: the band's width (24 px at 256^2)
EDGE_BAND_PX = 2  # kept pixels along the edge whose difference the offset matches
FADE_SHARE = 1 / 8  # of the map's side: how far into the region the offset fades out (32 px at 256^2)


def composite(generated: MaterialMaps, source: MaterialMaps, regenerated: dict[str, np.ndarray],
              tileable: bool) -> MaterialMaps:
    """An edit's maps: kept maps and pixels the source's exactly; regenerated pixels take on the
    offset that meets the kept ones along the mask's edge (`edge_offset`) and blend in over a
    ragged band inside their region's border (`height_ramp`), so no seam shows. `regenerated`:
    {map: (H, W), 1 = regenerated} of the maps sampled."""
    out = {}
    crevices = crevice_depth(source.diffuse, tileable)  # one boundary for every map of the material
    for name, src in source.items():
        if name not in regenerated:
            out[name] = src
            continue
        region = regenerated[name]
        inside = _distance_inside(region > 0, tileable)
        alpha = height_ramp(inside, crevices, max(FEATHER_PX, round(BAND_SHARE * min(region.shape))))[..., None]
        made = getattr(generated, name)
        if region.all():  # the whole map: no border to ramp in from
            alpha = np.ones_like(alpha)
        else:
            made = made + edge_offset(made, src, region, tileable) * (region[..., None] > 0)
            if name == "normal":  # unit vectors again (the kept ones are the source's as they are)
                made = unit_normals(made)
        out[name] = src * (1 - alpha) + made * alpha
    return MaterialMaps(**out)


def crevice_depth(diffuse: np.ndarray, wrap: bool) -> np.ndarray:
    """(H, W) in [-1, 1]: how much darker than its surroundings each texel of `diffuse` is (its
    luminance below a 9 px blur of it, over its spread), +1 for the deepest crevices."""
    luminance = diffuse[..., :3] @ np.float32([0.2126, 0.7152, 0.0722])
    pad = 12  # the blur's reach (4 sigma); OpenCV's blur cannot wrap by itself
    padded = cv2.copyMakeBorder(luminance, pad, pad, pad, pad, cv2.BORDER_WRAP if wrap else cv2.BORDER_REFLECT)
    # Cracks a few texels wide, not single dark texels: the front stays ragged without speckling.
    detail = (cv2.GaussianBlur(padded, (0, 0), 3.0) - cv2.GaussianBlur(padded, (0, 0), 1.0))[pad:-pad, pad:-pad]
    return np.clip(detail / max(2 * float(detail.std()), 1e-6), -1, 1).astype(np.float32)


def height_ramp(inside: np.ndarray, crevices: np.ndarray, band: float) -> np.ndarray:
    """(H, W) blend weight of the regenerated pixels: 0 on the mask's edge (the kept pixels stay
    exact), 1 deeper than `band` pixels in, and in between a ragged front that reaches the
    source's crevices first, as a height blend does (the new material settles in the cracks before
    it covers the tops), instead of a straight line."""
    t = np.clip(inside / band, 0.0, 1.0)
    t = np.clip(t + crevices * 1.2 * t * (1 - t), 0.0, 1.0)  # the crevice shift vanishes at both ends
    return (t * t * (3 - 2 * t)).astype(np.float32)  # smoothstep


def _distance_inside(inside: np.ndarray, wrap: bool) -> np.ndarray:
    """(H, W) distance of each texel of `inside` to the nearest texel outside it; across the map's
    sides when it wraps (a tileable map's region meets the kept texels of the opposite side)."""
    pad = min(inside.shape) // 2 if wrap else 0
    mask = inside.astype(np.uint8)
    if pad:
        mask = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_WRAP)
    distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    return distance[pad:pad + inside.shape[0], pad:pad + inside.shape[1]] if pad else distance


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
