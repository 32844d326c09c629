"""The VQ round trip on real scans (fixtures/real-pbr), per map as a fraction of the mean-colour
floor (the RMSE of a flat map of the material's mean): below 1 the VQ keeps more than a flat colour.
Each scan in the package's specular workflow (diffuse = albedo (1 - m), specular = lerp(0.04, albedo,
m), in linear light), the whole scan at --size px. With --fold K/N only that fold's scans (whole
families, as `train --hold-out K/N` leaves out); several VQs are compared on the same scans.

    python benchmarks/vq_real_folds.py matfuse_usd/weights/default RUN ... [--fold 0/4] [--size 256]

Prints, per VQ and map: the ratio of mean RMSEs, the median and worst per-scan ratio (and which
scan), then per family. A map flat in the scan (floor under 1/255: a dielectric's specular) has
no ratio; its count is printed and its RMSE kept in the mean RMSE.
"""

import argparse

import cv2
import numpy as np
import torch

from matfuse_lab.data.real_pbr import family_folds, load_real_pbr, specular_workflow
from matfuse_lab.evaluate import MAP_NAMES, round_trip, rmse
from matfuse_lab.train.common import read_config
from matfuse_lab.train.config import parse_fold
from matfuse_lab.train.ldm import load_vq_model
from matfuse_usd.maps import MaterialMaps

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("vqs", nargs="+", help="VQ run folders (state.pt) or model folders")
parser.add_argument("--real", default="../shared/fixtures/real-pbr")
parser.add_argument("--fold", default="", help="K/N: only fold K of N")
parser.add_argument("--size", type=int, default=256, help="px the scans are resized to (0: their own)")
args = parser.parse_args()
torch.set_grad_enabled(False)

scans = load_real_pbr(args.real)
if args.fold:
    k, n = parse_fold(args.fold)
    fold = set(family_folds(scans, n)[k])
    scans = [s for s in scans if s.name in fold]


def at_size(image: np.ndarray) -> np.ndarray:
    if not args.size or image.shape[0] == args.size:
        return image
    return cv2.resize(image, (args.size, args.size), interpolation=cv2.INTER_AREA).reshape(args.size, args.size, -1)


def maps_of(scan) -> MaterialMaps:
    normal = at_size(scan.normal)
    normal /= np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-6)
    return specular_workflow(at_size(scan.color), normal, at_size(scan.roughness), at_size(scan.metalness))


FLAT = 1 / 255
targets = [maps_of(s) for s in scans]
print(f"{len(scans)} scans{' of fold ' + args.fold if args.fold else ''}, at "
      f"{args.size or 'their own'} px; figures: VQ RMSE / mean-colour RMSE")
for path in args.vqs:
    vq = load_vq_model(path, read_config(path)).eval().vq
    errors = {m: [] for m in MAP_NAMES}
    floors = {m: [] for m in MAP_NAMES}
    for maps in targets:
        recon = round_trip(vq, maps)
        for m in MAP_NAMES:
            x = getattr(maps, m)
            errors[m].append(rmse(x, getattr(recon, m)))
            floors[m].append(rmse(x, x.mean(axis=(0, 1), keepdims=True)))
    print(path)
    for m in MAP_NAMES:
        err, floor = np.array(errors[m]), np.array(floors[m])
        varied = floor >= FLAT
        line = f"  {m:9s} RMSE {err.mean():.4f} floor {floor.mean():.4f}"
        if varied.any():
            ratios = np.where(varied, err / np.maximum(floor, FLAT), -np.inf)
            worst = int(np.argmax(ratios))
            line += (f"  ratio of means {err[varied].sum() / floor[varied].sum():.3f}"
                     f"  median {np.median(ratios[varied]):.3f}  worst {ratios[worst]:.2f} ({scans[worst].name})")
        if not varied.all():
            line += f"  ({(~varied).sum()} flat)"
        print(line)
    for family in sorted({s.family for s in scans}):
        pick = [i for i, s in enumerate(scans) if s.family == family]
        ratio = {m: (sum(errors[m][i] for i in pick if floors[m][i] >= FLAT),
                     sum(floors[m][i] for i in pick if floors[m][i] >= FLAT)) for m in MAP_NAMES}
        print(f"    {family:10s}" + "  ".join(f"{m} {e / f:.2f}" if f else f"{m} flat" for m, (e, f) in ratio.items()))
