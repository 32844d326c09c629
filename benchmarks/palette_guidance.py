"""Palette adherence against the guidance scale: mean CIE76 delta E (Hungarian matching) between
each requested palette and the palette of the generated diffuse, on the 12 held-out palettes and
seeds that `python -m matfuse_lab eval` uses (25 DDIM steps), one line per guidance scale.

    python benchmarks/palette_guidance.py [--model default|FOLDER] [--guidance 3 5 7.5 10]
"""

import argparse

import numpy as np

from matfuse_lab.evaluate import held_out_materials, palette_delta_e, palette_requests
from matfuse_usd.model.pipeline import MatFusePipeline

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default")
parser.add_argument("--guidance", type=float, nargs="+", default=[3.0, 5.0, 7.5, 10.0])
parser.add_argument("--device", default="auto")
args = parser.parse_args()

pipe = MatFusePipeline.from_pretrained(args.model, device=args.device)
samples = held_out_materials(12)
for guidance in args.guidance:
    requests = palette_requests(samples, resolution=256, steps=25, guidance_scale=guidance)
    scores = [palette_delta_e(s.palette, m.diffuse) for s, m in zip(samples, pipe(requests, progress=False))]
    print(f"guidance {guidance:5.1f}: palette delta E {np.mean(scores):5.1f}  (per material: "
          + " ".join(f"{x:.0f}" for x in scores) + ")", flush=True)
