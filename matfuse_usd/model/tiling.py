"""How seamlessly a map tiles."""

from __future__ import annotations

import numpy as np


def seam_ratio(image: np.ndarray) -> float:
    """Mean |difference| across the wrap edges / mean |difference| between interior neighbours.

    (H, W, C). About 1 for a map that tiles seamlessly; well above 1 where the wrap shows a seam.
    """
    img = np.asarray(image, dtype=np.float64)
    seam = np.concatenate([np.abs(img[0] - img[-1]).ravel(), np.abs(img[:, 0] - img[:, -1]).ravel()])
    interior = np.concatenate([np.abs(np.diff(img, axis=0)).ravel(), np.abs(np.diff(img, axis=1)).ravel()])
    return float(seam.mean() / max(interior.mean(), 1e-12))
