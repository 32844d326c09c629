"""Text adherence per family: which family prompts the model draws, and what it draws instead.

For each model and guidance scale given, generates `--seeds` samples per family prompt (seeds 100..,
as `python -m matfuse_lab eval`, which takes 2) with 25 DDIM steps, classifies them with the eval's family
classifier, and prints the overall accuracy, each family's hits, and the family a missed prompt's
samples were most often taken for. Beside each family: the classifier's hits on VQ round trips of as
many held-out materials of that family (about the most a prompt can score through this VQ).

`--prompts noun` (the eval's) prompts each family by its noun ("tree bark"); `--prompts caption` by
the captions of those held-out materials ("rough brown tree bark"), worded as the training captions
are: the difference tells whether a bare noun is what the model fails to follow.

    python benchmarks/text_families.py MODEL [MODEL ...] [--seeds 4] [--guidance 5 ...] [--prompts noun]
"""

import argparse
from collections import Counter

import numpy as np
import torch

from matfuse_lab.data.procedural import FAMILY_NAMES, generate
from matfuse_lab.evaluate import HELD_OUT_SEED, FamilyClassifier, round_trip, family_prompt
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

parser = argparse.ArgumentParser()
parser.add_argument("models", nargs="+", help="model folders (or 'default')")
parser.add_argument("--seeds", type=int, default=4)
parser.add_argument("--guidance", type=float, nargs="+", default=[5.0])
parser.add_argument("--prompts", choices=("noun", "caption"), default="noun")
args = parser.parse_args()

classifier = None
for model in args.models:
    pipe = MatFusePipeline.from_pretrained(model)
    size = pipe.model.config.resolution
    classifier = classifier or FamilyClassifier(size=size)
    held_out = [[generate(HELD_OUT_SEED + 95_000 + f * 100 + k, size, family=family) for k in range(args.seeds)]
                for f, family in enumerate(FAMILY_NAMES)]  # (families, seeds)
    with torch.no_grad():
        ceiling = np.array([[classifier.predict(round_trip(pipe.model.vq, s.maps)) == f for s in row]
                            for f, row in enumerate(held_out)])  # (families, seeds)
    prompts = [[family_prompt(family) if args.prompts == "noun" else s.caption for s in row]
               for family, row in zip(FAMILY_NAMES, held_out)]
    for guidance in args.guidance:
        requests = [MaterialRequest(prompt=prompts[f][k], seed=100 + k, resolution=size, steps=25,
                                    guidance_scale=guidance, sampler="ddim")
                    for f in range(len(FAMILY_NAMES)) for k in range(args.seeds)]
        predicted = np.array([classifier.predict(m) for m in pipe(requests, progress=False)])
        predicted = predicted.reshape(len(FAMILY_NAMES), args.seeds)  # (families, seeds)
        hits = predicted == np.arange(len(FAMILY_NAMES))[:, None]
        print(f"{model}, guidance {guidance:g}, {args.prompts} prompts: text family accuracy {hits.mean():.1%} over {hits.size} samples "
              f"(classifier on VQ round trips {ceiling.mean():.1%})", flush=True)
        for f, family in enumerate(FAMILY_NAMES):
            misses = Counter(FAMILY_NAMES[p] for p in predicted[f] if p != f).most_common(1)
            taken_for = f"; else {misses[0][0]} ({misses[0][1]})" if misses else ""
            print(f"  {family:<20} {hits[f].sum()}/{args.seeds} (VQ round trips {ceiling[f].sum()}/{args.seeds})"
                  f"{taken_for}", flush=True)
