"""Tileable photos: the seam and the detail along the edges after `make_seamless` (model/quilting.py).

    python benchmarks/photo_tiling.py [--real FOLDER] [--scans FOLDER]

For every real scan's colour map (fixtures/real-pbr, fixtures/real-materials) and the example photo:
the wrap seam (model/tiling.py: seam_ratio, about 1 when it tiles), the fine detail kept in the
border band (the outer 1/16 of each side: mean |image - its 1 px Gaussian blur| there over the
interior's; the diffusion band it replaces kept 0.27x), the share of pixels changed and the time.
Targets: median seam <= 1.2 and median border detail >= 0.7 of the interior.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from matfuse_usd.model.quilting import make_seamless  # noqa: E402
from matfuse_usd.model.tiling import seam_ratio  # noqa: E402
from matfuse_usd.textures import read_colour_image  # noqa: E402

FIXTURES = REPO.parent / "shared" / "fixtures"


def fine_detail(image: np.ndarray) -> np.ndarray:
    grey = image.mean(axis=2)
    return np.abs(grey - cv2.GaussianBlur(grey, (0, 0), 1.0))


def border_ratio(image: np.ndarray) -> float:
    n = image.shape[0]
    band = max(1, n // 16)
    border = np.ones(image.shape[:2], bool)
    border[band:-band, band:-band] = False
    detail = fine_detail(image)
    return float(detail[border].mean() / max(detail[~border].mean(), 1e-9))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real", default=str(FIXTURES / "real-pbr"))
    parser.add_argument("--scans", default=str(FIXTURES / "real-materials"))
    args = parser.parse_args()
    photos = sorted(Path(args.real).glob("*/color.png")) + sorted(Path(args.scans).glob("*/diffuse.png"))
    photos.append(REPO / "examples" / "requests" / "photo.png")
    rows = []
    print(f"{'photo':44s} {'px':>5s} {'seam before':>11s} {'after':>6s} {'border detail':>13s} {'changed':>8s} {'s':>6s}")
    for path in photos:
        image = read_colour_image(path)
        start = time.perf_counter()
        out = make_seamless(image)
        seconds = time.perf_counter() - start
        changed = float((np.abs(out - image).max(axis=2) > 0).mean())
        rows.append((seam_ratio(image), seam_ratio(out), border_ratio(out), changed, seconds))
        print(f"{path.parent.name[:44]:44s} {image.shape[0]:5d} {rows[-1][0]:11.2f} {rows[-1][1]:6.2f} "
              f"{rows[-1][2]:13.2f} {changed:8.1%} {seconds:6.2f}")
    seams, details = np.median([r[1] for r in rows]), np.median([r[2] for r in rows])
    worst = max(r[1] for r in rows)
    print(f"\nmedian seam {seams:.2f} (worst {worst:.2f}): {'met' if seams <= 1.2 else 'MISSED'} (<= 1.2); "
          f"median border detail {details:.2f}: {'met' if details >= 0.7 else 'MISSED'} (>= 0.7); "
          f"median time {np.median([r[4] for r in rows]):.2f} s")
    return 0 if seams <= 1.2 and details >= 0.7 else 1


if __name__ == "__main__":
    sys.exit(main())
