"""A photo made to tile by quilting its own pixels over its seams (Efros & Freeman 2001, "Image
Quilting for Texture Synthesis and Transfer": a patch of the texture itself, joined along the
minimum-error boundary cut), so that no pixel is blurred or invented.

The photo is rolled by half, so its wrap edges meet in a cross through the middle and its new
edges (its old centre) wrap onto each other by construction. A band over the vertical seam is
then covered with a strip of the photo from elsewhere, the one whose overlaps agree best with the
pixels beside the band, each overlap joined along the cut of least colour difference (dynamic
programming, one column per row); the horizontal seam the same way, with a strip of rows. Only the
band's pixels change, and they are the photo's own.
"""

from __future__ import annotations

import numpy as np

BAND = 1 / 16  # half-width of the covered band, of the photo's side
OVERLAP = 1 / 32  # overlap each side of the band, where a strip is cut into its neighbours


def make_seamless(photo: np.ndarray, band: float = BAND, overlap: float = OVERLAP) -> np.ndarray:
    """(H, W, C) -> (H, W, C) that tiles, rolled back so the photo's centre is where it was."""
    h, w = photo.shape[:2]
    rolled = np.roll(photo, (h // 2, w // 2), axis=(0, 1))
    out = _cover_column_seam(rolled, w // 2, max(2, round(w * band)), max(2, round(w * overlap)))
    out = _cover_column_seam(out.transpose(1, 0, 2), h // 2, max(2, round(h * band)),
                             max(2, round(h * overlap))).transpose(1, 0, 2)
    return np.ascontiguousarray(np.roll(out, (-(h // 2), -(w // 2)), axis=(0, 1)))


def _cover_column_seam(image: np.ndarray, seam: int, half_band: int, lap: int) -> np.ndarray:
    """`image` with columns [seam - half_band, seam + half_band) and an overlap `lap` each side
    replaced by the best-fitting strip of its own columns away from the seam."""
    width = image.shape[1]
    left, right = seam - half_band - lap, seam + half_band + lap  # the strip's span, overlaps included
    span = right - left
    beside_left, beside_right = image[:, left:left + lap], image[:, right - lap:right]
    best, best_cost = None, np.inf
    for start in range(0, width - span + 1, max(1, lap // 2)):
        if start < right and start + span > left:  # a strip over the seam itself would bring it along
            continue
        strip = image[:, start:start + span]
        cost = (np.square(strip[:, :lap] - beside_left).sum() + np.square(strip[:, -lap:] - beside_right).sum())
        if cost < best_cost:
            best, best_cost = strip, cost
    if best is None:  # too small a photo to find a strip beside the band
        return image
    out = image.copy()
    patch = best.copy()
    # left overlap: the image's own pixels left of the cut, the strip's right of it; right overlap mirrored
    keep_left = _cut_mask(np.square(best[:, :lap] - beside_left).sum(axis=2))
    patch[:, :lap] = np.where(keep_left[..., None], beside_left, best[:, :lap])
    keep_right = _cut_mask(np.square(best[:, -lap:] - beside_right).sum(axis=2)[:, ::-1])[:, ::-1]
    patch[:, -lap:] = np.where(keep_right[..., None], beside_right, best[:, -lap:])
    out[:, left:right] = patch
    return out


def _cut_mask(error: np.ndarray) -> np.ndarray:
    """(H, W) overlap error -> (H, W) bool, True left of the top-to-bottom path of least total error
    (one column per row, moving at most one column between rows)."""
    h, w = error.shape
    cost = error.astype(np.float64).copy()
    for r in range(1, h):
        above = cost[r - 1]
        neighbours = np.stack([np.r_[np.inf, above[:-1]], above, np.r_[above[1:], np.inf]])
        cost[r] += neighbours.min(axis=0)
    path = np.empty(h, np.int64)
    path[-1] = int(np.argmin(cost[-1]))
    for r in range(h - 2, -1, -1):
        c = path[r + 1]
        lo, hi = max(c - 1, 0), min(c + 2, w)
        path[r] = lo + int(np.argmin(cost[r, lo:hi]))
    return np.arange(w)[None, :] < path[:, None]
