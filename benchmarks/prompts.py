"""Prompts as artists type them (matfuse_usd/lab/evaluate_prompts.py): family, colour, metal, adjective.

    python benchmarks/prompts.py [MODEL ...] [--seeds 2] [--json OUT]

Prints each model's shares and the targets (family >= 75 %, colour words >= 85 %, metals >= 85 %)
met or missed, then the prompts any model missed. Samples: 256^2, the request defaults (DPM-Solver++
2M, 12 steps, guidance 5), seeds 200...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from matfuse_usd.lab.evaluate import FamilyClassifier  # noqa: E402
from matfuse_usd.lab.evaluate_prompts import evaluate_prompts  # noqa: E402
from matfuse_usd.model.pipeline import MatFusePipeline  # noqa: E402

TARGETS = {"family": 0.75, "colour": 0.85, "metal": 0.85}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=["default"])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--json", help="write every model's figures here")
    args = parser.parse_args()
    classifier, reports = None, {}
    for model in args.models:
        pipe = MatFusePipeline.from_pretrained(model, device="cpu")
        classifier = classifier or FamilyClassifier(size=pipe.model.config.resolution)
        reports[model] = evaluate_prompts(pipe, classifier, seeds=args.seeds, size=pipe.model.config.resolution)
    all_met = True
    for model, r in reports.items():
        print(f"{model}: {r['prompts']} prompts x {r['seeds']} seeds")
        for kind in ("family", "colour", "metal", "adjective"):
            target = TARGETS.get(kind)
            verdict = "" if target is None else ("  met" if r[kind] >= target else f"  MISSED (>= {target:.0%})")
            all_met &= target is None or r[kind] >= target
            print(f"  {kind:9s} {r[kind]:6.1%} of {r['counts'][kind]}{verdict}")
    print("\nmissed prompts (hits per model, in the order given):")
    for i, row in enumerate(next(iter(reports.values()))["rows"]):
        per_model = [reports[m]["rows"][i] for m in reports]
        misses = [{k: v for k, v in rw.items() if k.endswith("_hits") and not all(v)} for rw in per_model]
        if any(misses):
            cells = "   ".join(", ".join(f"{k[:-5]} {sum(v)}/{len(v)}" for k, v in rw.items() if k.endswith("_hits"))
                               + (f" (taken for {', '.join(rw['taken_for'])})" if "taken_for" in rw else "")
                               for rw in per_model)
            print(f"  {row['prompt']:36s} {cells}")
    if args.json:
        plain = lambda v: v.item() if hasattr(v, "item") else str(v)  # noqa: E731  (numpy scalars)
        Path(args.json).write_text(json.dumps(reports, indent=1, default=plain) + "\n")
    return 0 if all_met else 1


if __name__ == "__main__":
    sys.exit(main())
