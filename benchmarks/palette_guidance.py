"""Palette adherence against the guidance scale: mean CIE76 delta E (Hungarian matching) between
each requested palette and the palette of the generated diffuse, on the 12 held-out palettes and
seeds that `matfuse-usd eval` uses (25 DDIM steps), one line per guidance scale.

    python benchmarks/palette_guidance.py [--model default|FOLDER] [--guidance 3 5 7.5 10]
"""

import argparse

import numpy as np

from matfuse_usd.data.procedural import generate
from matfuse_usd.evaluate import HELD_OUT_SEED, palette_delta_e
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default")
parser.add_argument("--guidance", type=float, nargs="+", default=[3.0, 5.0, 7.5, 10.0])
parser.add_argument("--device", default="auto")
args = parser.parse_args()

pipe = MatFusePipeline.from_pretrained(args.model, device=args.device)
samples = [generate(s, 256) for s in range(HELD_OUT_SEED + 10_000, HELD_OUT_SEED + 10_012)]
for guidance in args.guidance:
    requests = [MaterialRequest(palette=tuple(map(tuple, s.palette)), seed=i, resolution=256, steps=25,
                                guidance_scale=guidance) for i, s in enumerate(samples)]
    scores = [palette_delta_e(s.palette, m.diffuse) for s, m in zip(samples, pipe(requests, progress=False))]
    print(f"guidance {guidance:5.1f}: palette delta E {np.mean(scores):5.1f}  (per material: "
          + " ".join(f"{x:.0f}" for x in scores) + ")", flush=True)
