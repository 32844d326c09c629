"""From lit radiance to a picture a reviewer can trust: automatic exposure and a filmic tone curve.

pyrender writes 8-bit gamma-2.2 pixels clipped at 1, so the linear (HDR) picture is recovered from
two renders whose lights differ by `BRACKET` (4 EV): the brighter one where it is below its clip,
the dimmer one, scaled back up, above it. The exposure then keys the median foreground luminance
to mid-grey, and the ACES fit, on luminance, rolls highlights off instead of clipping them.
"""

from __future__ import annotations

import numpy as np

from ..maps import linear_to_srgb

BRACKET = 16.0  # light ratio of the two renders: highlights up to 16x the brighter one's clip
MID_GREY = 0.18  # what the median foreground luminance is exposed to
_CLIP = 250 / 255  # an 8-bit gamma value at or above this may be clipped
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709 / sRGB primaries


def aces_filmic(x: np.ndarray) -> np.ndarray:
    """Narkowicz (2015), "ACES Filmic Tone Mapping Curve": a rational fit of the ACES reference
    rendering and output transforms for linear sRGB; 0.18 maps to 0.27, display white at ~7.2."""
    x = np.maximum(np.asarray(x, np.float32), 0)
    return np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0, 1)


def tone_map(linear: np.ndarray) -> np.ndarray:
    """(..., 3) linear HDR -> display-linear [0, 1]: the ACES curve on luminance, colours scaled
    with it, and a colour too saturated to fit scaled down to the gamut's edge. Hue and saturation
    are kept (a reviewer judges a material's colour); only such a colour's brightness gives way."""
    lum = np.maximum(luminance(linear), 1e-9)[..., None]
    rgb = np.maximum(linear, 0) * (aces_filmic(lum) / lum)
    return rgb / np.maximum(rgb.max(axis=-1, keepdims=True), 1.0)


def decode(pixels: np.ndarray) -> np.ndarray:
    """pyrender's 8-bit output (gamma 2.2) -> linear values."""
    return (np.asarray(pixels, np.float32) / 255.0) ** 2.2


def merge(bright: np.ndarray, dim: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear HDR at the bright render's scale, from two 8-bit renders `BRACKET` apart."""
    clipped = (np.asarray(bright[..., :3]) / 255.0 >= _CLIP).any(axis=2, keepdims=True)
    return np.where(clipped, decode(dim[..., :3]) * BRACKET, decode(bright[..., :3]))


def luminance(linear: np.ndarray) -> np.ndarray:
    return linear[..., :3] @ _LUMINANCE


def metered_ev(linear: np.ndarray, foreground: np.ndarray) -> float | None:
    """The exposure (EV) that keys the median luminance of the lit foreground to mid-grey; None
    when the foreground is black or too small to meter. Pixels below 1/1000 of the brightest are
    left out: faces no light reaches would otherwise pull the key to black."""
    values = luminance(linear)[foreground]
    values = values[values > values.max(initial=0) * 1e-3]
    if values.size < 16:
        return None
    key = float(np.median(values))
    return None if key <= 1e-9 else float(np.log2(MID_GREY / key))


def to_display(hdr: np.ndarray, alpha: np.ndarray, background) -> np.ndarray:
    """Exposed linear HDR, rendered over black (so premultiplied by `alpha`, the (H, W, 1)
    coverage) -> sRGB over `background`."""
    shown = linear_to_srgb(tone_map(hdr / np.maximum(alpha, 1e-3)))
    return (shown * alpha + np.asarray(background, np.float32) * (1 - alpha)).astype(np.float32)
