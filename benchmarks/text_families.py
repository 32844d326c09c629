"""Text adherence per family: which family prompts the model draws, and what it draws instead.

For each model and guidance scale given, generates `--seeds` samples per family prompt (seeds 100..,
as `matfuse-usd eval`, which takes 2) with 25 DDIM steps, classifies them with the eval's family
classifier, and prints the overall accuracy, each family's hits, and the family a missed prompt's
samples were most often taken for.

    python benchmarks/text_families.py MODEL [MODEL ...] [--seeds 4] [--guidance 5 ...]
"""

import argparse
from collections import Counter

import numpy as np

from matfuse_usd.data.procedural import FAMILY_NAMES
from matfuse_usd.evaluate import FamilyClassifier, family_prompt
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

parser = argparse.ArgumentParser()
parser.add_argument("models", nargs="+", help="model folders (or 'default')")
parser.add_argument("--seeds", type=int, default=4)
parser.add_argument("--guidance", type=float, nargs="+", default=[5.0])
args = parser.parse_args()

classifier = None
for model in args.models:
    pipe = MatFusePipeline.from_pretrained(model)
    size = pipe.model.config.resolution
    classifier = classifier or FamilyClassifier(size=size)
    for guidance in args.guidance:
        requests = [MaterialRequest(prompt=family_prompt(family), seed=100 + k, resolution=size, steps=25,
                                    guidance_scale=guidance, sampler="ddim")
                    for family in FAMILY_NAMES for k in range(args.seeds)]
        predicted = np.array([classifier.predict(m) for m in pipe(requests, progress=False)])
        predicted = predicted.reshape(len(FAMILY_NAMES), args.seeds)  # (families, seeds)
        hits = predicted == np.arange(len(FAMILY_NAMES))[:, None]
        print(f"{model}, guidance {guidance:g}: text family accuracy {hits.mean():.1%} over {hits.size} samples",
              flush=True)
        for f, family in enumerate(FAMILY_NAMES):
            misses = Counter(FAMILY_NAMES[p] for p in predicted[f] if p != f)
            taken_for = f"; else {misses.most_common(1)[0][0]} ({misses.most_common(1)[0][1]})" if misses else ""
            print(f"  {family:<20} {hits[f].sum()}/{args.seeds}{taken_for}", flush=True)
