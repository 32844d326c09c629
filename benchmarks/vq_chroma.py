"""How much of a diffuse map's colour a model's VQ keeps, and whether the codebooks or the
encoder/decoder lose it: mean Lab chroma and diffuse RMSE of the truth, of the decoded quantised
latent and of the decoded unquantised latent, the palette delta E of the quantised round trip (what
`python -m matfuse_lab eval` reports as palette_delta_e_vq_round_trip, on its first 12 materials), and codes
used per map, on held-out materials; then the eval's VQ table (per-map round-trip RMSE beside the
trivial floor), so that a `train vq` run can be compared with a shipped model before it has an LDM.

    python benchmarks/vq_chroma.py [--vq default|MODEL_FOLDER|VQ_RUN_FOLDER] [--count 24]
"""

import argparse

import numpy as np
import torch
from skimage.color import rgb2lab

from matfuse_lab.evaluate import evaluate_vq, held_out_materials, palette_delta_e
from matfuse_usd.maps import MAP_NAMES, MaterialMaps
from matfuse_usd.model.pipeline import DEFAULT_MODEL
from matfuse_usd.model.vq import MultiEncoderVQ
from matfuse_lab.train.common import read_vq

parser = argparse.ArgumentParser()
parser.add_argument("--vq", default="default", help="a model folder or a `train vq` run folder")
parser.add_argument("--count", type=int, default=24)
args = parser.parse_args()

config, weights = read_vq(DEFAULT_MODEL if args.vq == "default" else args.vq)
vq = MultiEncoderVQ(config)
vq.load_state_dict(weights)
vq = vq.float().eval()
samples = held_out_materials(args.count)
truth = torch.stack([torch.from_numpy(s.maps.to_packed()) for s in samples])  # (N, 12, 256, 256)
with torch.no_grad():
    h = vq.pre_quant(truth)
    quantised, _, indices = vq.quantize(h)
    decoded = {"truth": truth, "decode(quantised)": vq.decode(quantised).clamp(-1, 1),
               "decode(unquantised)": vq.decode(h).clamp(-1, 1)}


def chroma(rgb: np.ndarray) -> float:
    lab = rgb2lab(np.clip(rgb, 0, 1))
    return float(np.hypot(lab[..., 1], lab[..., 2]).mean())


for name, maps in decoded.items():
    diffuse = [MaterialMaps.from_packed(m).diffuse for m in maps]
    rmse = np.sqrt(np.mean([(d - s.maps.diffuse) ** 2 for d, s in zip(diffuse, samples)]))
    print(f"{name:20s} mean Lab chroma {np.mean([chroma(d) for d in diffuse]):5.1f}   diffuse RMSE {rmse:.3f}")
round_trips = [MaterialMaps.from_packed(m).diffuse for m in decoded["decode(quantised)"]]
palette = [palette_delta_e(s.palette, d) for s, d in zip(samples, round_trips)]
print(f"palette delta E of the round trip: {np.mean(palette):.1f} (first 12: {np.mean(palette[:12]):.1f})")
for i, name in enumerate(MAP_NAMES):
    print(f"{name:10s} codes used: {len(torch.unique(indices[i]))} of {vq.config.n_embed}")
table = evaluate_vq(vq)
for name in MAP_NAMES:
    row = table[name]
    print(f"{name:10s} round-trip RMSE {row['vq']:.4f}  (half the mean-colour floor {row['mean_colour'] / 2:.4f}, "
          f"2 px blur {row['blur_2px']:.4f})")
print(f"render     round-trip RMSE {table['render']:.4f}")
