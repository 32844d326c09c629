"""Whether a VQ keeps a metal's colour: the Physically Based database's 32 measured metals, each as
a flat material (F0 as the specular, no diffuse, a flat normal, roughness 0.3) at 64 px, through
the VQ's round trip. A flat colour is the easiest thing a VQ can be asked to keep; a decoder that
has learned only a few metals answers each F0 with the nearest of those.

    python benchmarks/vq_metal_colours.py matfuse_usd/weights/default RUN ...

Prints per VQ the CIEDE2000 colour difference between the specular map in and out (the middle
32 px, sRGB-encoded as the map is stored): median, 90th percentile and worst, then each metal's
F0 in and out, largest first. Deterministic: no timing, one run is the figure.
"""

import argparse

import numpy as np
import torch
from skimage.color import deltaE_ciede2000, rgb2lab

from matfuse_lab.metrics import round_trip
from matfuse_lab.train.common import read_config
from matfuse_lab.train.ldm import load_vq_model
from matfuse_usd.maps import MaterialMaps, linear_to_srgb
from matfuse_usd.priors.lexicon import database

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("vqs", nargs="+", help="VQ run folders (state.pt) or model folders")
parser.add_argument("--list", type=int, default=8, help="metals listed per VQ, worst first")
args = parser.parse_args()
torch.set_grad_enabled(False)

SIZE = 64
metals = [m for m in database().values() if m.metal]
targets = []
for metal in metals:
    f0 = linear_to_srgb(np.float32(metal.f0))  # clipped to 1 (gold's measured red is 1.059)
    targets.append(MaterialMaps(diffuse=np.zeros((SIZE, SIZE, 3), np.float32),
                                normal=np.tile(np.float32([0.5, 0.5, 1.0]), (SIZE, SIZE, 1)),
                                roughness=np.full((SIZE, SIZE, 1), 0.3, np.float32),
                                specular=np.tile(f0, (SIZE, SIZE, 1))))

middle = slice(SIZE // 4, 3 * SIZE // 4)  # clear of the borders, where a VQ's padding shows
print(f"{len(metals)} measured metals, flat, {SIZE} px; CIEDE2000 of the specular map, in -> out")
for path in args.vqs:
    vq = load_vq_model(path, read_config(path)).eval().vq
    rows = []
    for metal, maps in zip(metals, targets):
        before = maps.specular[middle, middle].mean(axis=(0, 1))
        after = np.clip(round_trip(vq, maps).specular[middle, middle].mean(axis=(0, 1)), 0, 1)
        rows.append((float(deltaE_ciede2000(rgb2lab(before[None, None]), rgb2lab(after[None, None]))[0, 0]),
                     metal.name, before, after))
    rows.sort(key=lambda row: -row[0])
    errors = np.array([row[0] for row in rows])
    print(f"{path}: median {np.median(errors):.1f}  90th percentile {np.percentile(errors, 90):.1f}  "
          f"worst {errors[0]:.1f}")
    for error, name, before, after in rows[:args.list]:
        print(f"  {error:5.1f}  {name:24s} {np.round(before, 3)} -> {np.round(after, 3)}")
