"""How much of a real scan's relief its colour map's luminance carries: per scan, the best
luminance-height normal with its strength, sign and blur chosen knowing the true normal (an
oracle no estimator has), against a flat normal, as mean angular error.

    python matfuse_lab/notes/relief_in_luminance.py [../shared/fixtures/real-pbr] > relief_in_luminance.txt

Prints a line per scan, then the median ratio and the share of scans under 0.8.
"""

import sys

import numpy as np

from matfuse_lab.data.real_pbr import load_real_pbr
from matfuse_lab.evaluate_reference import angular_error, luminance_normal

STRENGTHS = (-8, -4, -2, -1, -0.5, -0.25, 0.25, 0.5, 1, 2, 4, 8)  # negative: dark is high
BLURS = (0.5, 1.5, 4)  # the height's Gaussian, in pixels at 256 px


def main(folder: str) -> None:
    ratios = []
    for m in load_real_pbr(folder):
        truth = m.normal * 0.5 + 0.5
        flat = angular_error(np.broadcast_to(np.float32([0.5, 0.5, 1]), truth.shape), truth)
        best, strength, blur = min((angular_error(luminance_normal(m.color, s, b), truth), s, b)
                                   for s in STRENGTHS for b in BLURS)
        ratios.append(best / flat)
        print(f"{m.family:10s} {m.name[:40]:40s} flat {flat:6.2f} oracle {best:6.2f} ({best / flat:.2f}) "
              f"strength {strength} blur {blur}", flush=True)
    ratios = np.array(ratios)
    print(f"median oracle / flat {np.median(ratios):.3f}; under 0.8: {(ratios < 0.8).sum()} of {len(ratios)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/fixtures/real-pbr")
