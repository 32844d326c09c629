"""Relief and fine detail of real scans against the procedural training data (with and without variants).

    python benchmarks/relief_statistics.py [--real FOLDER] [--count 104]

Per set: the normal maps' tilt (angle from the surface normal) at the 25th, 50th and 90th
percentile, and the gradient energy of the diffuse and normal maps per octave of spatial frequency
(the radial power spectrum of the finite differences, summed over octaves of 2-4, 4-8, ..., 64-128
cycles per 256 px): where a generator's detail sits beside a scan's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from matfuse_lab.data.procedural import FAMILY_NAMES, procedural_maps  # noqa: E402
from matfuse_lab.evaluate import at_size, real_materials  # noqa: E402
from matfuse_usd.textures import read_maps  # noqa: E402

OCTAVES = [(2, 4), (4, 8), (8, 16), (16, 32), (32, 64), (64, 128)]


def tilt(normal: np.ndarray) -> np.ndarray:
    n = normal * 2 - 1
    n = n / np.linalg.norm(n, axis=2, keepdims=True)
    return np.degrees(np.arccos(np.clip(n[..., 2], -1, 1)))


def octave_energy(image: np.ndarray) -> np.ndarray:
    """Gradient power per octave of frequency (cycles per image side), of a 256^2 image's luminance."""
    grey = image.mean(axis=2)
    power = 0
    for axis in (0, 1):
        d = np.diff(grey, axis=axis, append=np.take(grey, [0], axis=axis))
        power = power + np.abs(np.fft.fft2(d)) ** 2
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(grey.shape[0]) * grey.shape[0], np.fft.fftfreq(grey.shape[1]) * grey.shape[1],
                              indexing="ij"))
    return np.array([power[(f >= lo) & (f < hi)].sum() for lo, hi in OCTAVES]) / grey.size ** 2


def describe(name: str, materials: list) -> None:
    tilts = np.concatenate([tilt(m.normal).ravel() for m in materials])
    diffuse = np.mean([octave_energy(m.diffuse) for m in materials], axis=0)
    normal = np.mean([octave_energy(m.normal) for m in materials], axis=0)
    p25, p50, p90 = np.percentile(tilts, [25, 50, 90])
    print(f"{name:28s} tilt p25 {p25:5.1f}  p50 {p50:5.1f}  p90 {p90:5.1f}   "
          f"diffuse {' '.join(f'{v:.1e}' for v in diffuse)}   normal {' '.join(f'{v:.1e}' for v in normal)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real", default=str(REPO.parent / "shared" / "fixtures" / "real-materials"))
    parser.add_argument("--count", type=int, default=4 * len(FAMILY_NAMES))
    args = parser.parse_args()
    print(f"gradient energy per octave (cycles per 256 px): {', '.join(f'{lo}-{hi}' for lo, hi in OCTAVES)}")
    real = [at_size(read_maps(f), 256) for f in real_materials(args.real)]
    for folder, m in zip(real_materials(args.real), real):
        describe(f"scan {folder.name}", [m])
    describe("scans, all", real)
    seeds = range(2_000_000, 2_000_000 + args.count)
    describe("procedural", [procedural_maps(s, 256)[0] for s in seeds])
    describe("procedural with variants", [procedural_maps(s, 256, variants=True)[0] for s in seeds])


if __name__ == "__main__":
    main()
