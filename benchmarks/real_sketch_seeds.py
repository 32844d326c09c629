"""Sketch adherence on real materials over several seeds: edge F1 between each material's sketch
(`evaluate.real_sketch`, as `matfuse-usd eval --real` takes it) and the edges of samples generated
from it (25 DDIM steps, guidance 5), for each model given. The eval scores one seed per material;
this averages over `--seeds`.

    python benchmarks/real_sketch_seeds.py MODEL [MODEL ...] [--folder FOLDER] [--seeds 8]
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np

from matfuse_usd.conditions import extract_sketch
from matfuse_usd.evaluate import _at_size, _render, edge_f1, real_materials, real_sketch
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest
from matfuse_usd.textures import read_maps, write_image

parser = argparse.ArgumentParser()
parser.add_argument("models", nargs="+", help="model folders (or 'default')")
parser.add_argument("--folder", default="../shared/fixtures/real-materials")
parser.add_argument("--seeds", type=int, default=8)
args = parser.parse_args()
folders = real_materials(args.folder)

for model in args.models:
    pipe = MatFusePipeline.from_pretrained(model)
    size = pipe.model.config.resolution
    with tempfile.TemporaryDirectory() as tmp:
        sketches, requests = [], []
        for i, folder in enumerate(folders):
            sketches.append(real_sketch(folder, _at_size(read_maps(folder), size)))
            write_image(Path(tmp) / f"sketch_{i}.png", sketches[-1])
            requests += [MaterialRequest(sketch=str(Path(tmp) / f"sketch_{i}.png"), seed=seed, resolution=size,
                                         steps=25, guidance_scale=5.0, sampler="ddim") for seed in range(args.seeds)]
        out = pipe(requests, progress=False)
    f1 = np.array([edge_f1(sketches[i // args.seeds], extract_sketch(_render(m))) for i, m in enumerate(out)])
    f1 = f1.reshape(len(folders), args.seeds)  # (materials, seeds)
    print(f"{model}: sketch edge F1 {f1.mean():.3f} over {f1.size} samples; per material "
          + " ".join(f"{f.name} {x:.3f}" for f, x in zip(folders, f1.mean(1))), flush=True)
