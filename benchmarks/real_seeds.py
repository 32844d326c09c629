"""Palette and sketch adherence on real materials over several seeds, for each model given: the
palette ΔE between each material's palette and the palettes of samples generated from it, and the
edge F1 between each material's sketch (`evaluate.real_sketch`, as `python -m matfuse_lab eval --real` takes
it) and the edges of samples generated from it (25 DDIM steps, guidance 5). The eval scores one
seed per material; this averages over `--seeds`.

    python benchmarks/real_seeds.py MODEL [MODEL ...] [--folder FOLDER] [--seeds 8]
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np

from matfuse_usd.palette_sketch import extract_palette, extract_sketch
from matfuse_lab.evaluate import at_size, preview_render, edge_f1, palette_delta_e, real_materials, real_sketch
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest, read_inputs
from matfuse_usd.textures import read_maps, write_image

parser = argparse.ArgumentParser()
parser.add_argument("models", nargs="+", help="model folders (or 'default')")
parser.add_argument("--folder", default="../shared/fixtures/real-materials")
parser.add_argument("--seeds", type=int, default=8)
args = parser.parse_args()
folders = real_materials(args.folder)


def per_material(scores: list[float]) -> np.ndarray:
    return np.array(scores).reshape(len(folders), args.seeds).mean(1)  # (materials,)


for model in args.models:
    pipe = MatFusePipeline.from_pretrained(model)
    size = pipe.model.config.resolution
    base = dict(resolution=size, steps=25, guidance_scale=5.0, sampler="ddim")
    materials = [at_size(read_maps(f), size) for f in folders]
    palettes = [extract_palette(m.diffuse) for m in materials]
    with tempfile.TemporaryDirectory() as tmp:
        sketches, requests = [], []
        for i, (folder, maps) in enumerate(zip(folders, materials)):
            sketches.append(real_sketch(folder, maps))
            write_image(Path(tmp) / f"sketch_{i}.png", sketches[-1])
            requests += [MaterialRequest(sketch=str(Path(tmp) / f"sketch_{i}.png"), seed=seed, **base)
                         for seed in range(args.seeds)]
        requests += [MaterialRequest(palette=tuple(map(tuple, palettes[i])), seed=seed, **base)
                     for i in range(len(folders)) for seed in range(args.seeds)]
        out = pipe(requests, [read_inputs(r) for r in requests], progress=False)
    n = len(folders) * args.seeds
    f1 = per_material([edge_f1(sketches[i // args.seeds], extract_sketch(preview_render(m))) for i, m in enumerate(out[:n])])
    de = per_material([palette_delta_e(palettes[i // args.seeds], m.diffuse) for i, m in enumerate(out[n:])])
    for name, scores in (("sketch edge F1", f1), ("palette delta E", de)):
        print(f"{model}: {name} {scores.mean():.3f} over {n} samples; per material "
              + " ".join(f"{f.name} {x:.3f}" for f, x in zip(folders, scores)), flush=True)
