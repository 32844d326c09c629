"""Whether a VQ keeps a coloured metal's hue on a pattern it has not seen in that hue: the real-pbr
gold (godotmattest metal034) and copper (metal035) scans, then four grey metal scans each recoloured
per pixel to the gold's and the copper's hue (its linear grey times the hue, so the pattern stays),
at 256 px, through the VQ's round trip.

    python benchmarks/vq_metal_hues.py matfuse_usd/weights/default RUN ...

Prints per VQ and input the specular's chroma (the mean per-pixel spread of its sRGB channels) in
and out, and their mean ratio out / in (1: the hue kept; 0: a grey metal). Judge a VQ that held the
two scans out of training (fold 1 of 4 holds both). Deterministic: one run is the figure.
"""

import argparse
import dataclasses

import cv2
import numpy as np
import torch

from matfuse_lab.data.real_pbr import load_real_pbr, specular_workflow
from matfuse_lab.metrics import round_trip
from matfuse_lab.train.common import read_config
from matfuse_lab.train.ldm import load_vq_model
from matfuse_usd.maps import linear_to_srgb, srgb_to_linear

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("vqs", nargs="+", help="VQ run folders (state.pt) or model folders")
parser.add_argument("--real", default="../shared/fixtures/real-pbr")
args = parser.parse_args()
torch.set_grad_enabled(False)

SIZE = 256
COLOURED = {"gold": "godotmattest__metal034", "copper": "godotmattest__metal035"}
GREY = ("simonwadsack__metal", "godotmattest__metal036", "llamaswithhats__Metal009_brushed_steel",
        "wirehouse__metal_plate_02")
scans = {scan.name: scan for scan in load_real_pbr(args.real)}


def resized(image: np.ndarray) -> np.ndarray:
    return cv2.resize(image, (SIZE, SIZE), interpolation=cv2.INTER_AREA).reshape(SIZE, SIZE, -1)


def scan_maps(name: str):
    scan = scans[name]
    normal = resized(scan.normal)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    return specular_workflow(resized(scan.color), normal, resized(scan.roughness), resized(scan.metalness))


def hue(maps) -> np.ndarray:
    """(3,) the mean linear colour of the metal's pixels (above any dielectric's 0.12), over its mean."""
    linear = srgb_to_linear(maps.specular).reshape(-1, 3)
    colour = linear[linear.max(axis=1) > 0.12].mean(axis=0)
    return colour / colour.mean()


def recoloured(maps, to: np.ndarray):
    grey = srgb_to_linear(maps.specular).mean(axis=2, keepdims=True)
    return dataclasses.replace(maps, specular=linear_to_srgb(np.clip(grey * to, 0, 1)).astype(np.float32))


def chroma(specular: np.ndarray) -> float:
    return float(specular.std(axis=2).mean())


inputs = {f"{key} scan": scan_maps(name) for key, name in COLOURED.items()}
hues = {key: hue(inputs[f"{key} scan"]) for key in COLOURED}
for name in GREY:
    for key, to in hues.items():
        inputs[f"{name.split('__')[-1]} as {key}"] = recoloured(scan_maps(name), to)
print(f"specular chroma in -> out at {SIZE} px; hues (linear, mean 1): "
      + ", ".join(f"{key} {np.round(to, 2)}" for key, to in hues.items()))
for path in args.vqs:
    vq = load_vq_model(path, read_config(path)).eval().vq
    rows = [(label, chroma(maps.specular), chroma(round_trip(vq, maps).specular)) for label, maps in inputs.items()]
    print(f"{path}: mean ratio out / in {np.mean([out / into for _, into, out in rows]):.2f}")
    for label, into, out in rows:
        print(f"  {label:32s} {into:.3f} -> {out:.3f}")
