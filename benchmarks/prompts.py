"""Prompts as artists type them: family, colour word, metal, adjective (matfuse_lab/evaluate_prompts.py)
and measured materials (matfuse_lab/evaluate_measured.py), with the prompt's priors off and on.

    python benchmarks/prompts.py [MODEL ...] [--seeds 2] [--priors off on] [--steps N] [--dtype fp32] [--json OUT]

Prints each model's shares per priors setting and the targets met or missed (family >= 75 % and not
below priors off, colour words >= 85 %, metals >= 85 %, measured materials >= 85 %: the mean albedo
or F0 within dE 20 of the Physically Based database with the right specular kind), then the prompts
any run missed. Samples: 256^2, the request defaults (DPM-Solver++ 2M, 8 steps, guidance 5; `--steps` changes
the steps), seeds 200..., fp32 (`--dtype`: another precision, e.g. auto's choice on this machine).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from matfuse_lab.evaluate import FamilyClassifier  # noqa: E402
from matfuse_lab.evaluate_measured import MAX_DELTA_E, evaluate_measured  # noqa: E402
from matfuse_lab.evaluate_prompts import evaluate_prompts  # noqa: E402
from matfuse_usd.limits import DEFAULT_STEPS  # noqa: E402
from matfuse_usd.model.devices import DTYPES  # noqa: E402
from matfuse_usd.model.pipeline import MatFusePipeline  # noqa: E402

TARGETS = {"family": 0.75, "colour": 0.85, "metal": 0.85, "measured": 0.85}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=["default"])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--priors", nargs="+", default=["off", "on"], choices=("off", "on"))
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--dtype", default="fp32", choices=DTYPES)
    parser.add_argument("--json", help="write every run's figures here")
    args = parser.parse_args()
    classifier, reports = None, {}
    for model in args.models:
        pipe = MatFusePipeline.from_pretrained(model, device="cpu", dtype=args.dtype)
        size = pipe.model.config.resolution
        classifier = classifier or FamilyClassifier(size=size)
        for priors in args.priors:
            settings = dict(size=size, priors=priors, steps=args.steps)
            report = evaluate_prompts(pipe, classifier, seeds=args.seeds, **settings)
            report["measured_report"] = evaluate_measured(pipe, seeds=args.seeds, **settings)
            report["measured"] = report["measured_report"]["measured"]
            reports[f"{model} priors {priors}"] = report
    all_met = True
    for name, r in reports.items():
        m = r["measured_report"]
        print(f"{name}: {r['prompts']} prompts x {r['seeds']} seeds, {m['prompts']} measured-material prompts, "
              f"{args.dtype}")
        for kind in ("family", "colour", "metal", "adjective", "measured"):
            target = TARGETS.get(kind)
            verdict = "" if target is None else ("  met" if r[kind] >= target else f"  MISSED (>= {target:.0%})")
            all_met &= target is None or r[kind] >= target
            count = m["prompts"] * m["seeds"] if kind == "measured" else r["counts"][kind]
            print(f"  {kind:9s} {r[kind]:6.1%} of {count}{verdict}")
        print(f"  measured: specular kind right {m['kind']:.1%}, median dE {m['median_delta_e']:.1f} "
              f"(hit: within {MAX_DELTA_E:g} and the right kind)")
    names = list(reports)
    print("\nmissed prompts (hits per run, in the order given: " + "; ".join(names) + "):")
    for i, row in enumerate(reports[names[0]]["rows"]):
        per_run = [reports[n]["rows"][i] for n in names]
        misses = [{k: v for k, v in rw.items() if k.endswith("_hits") and not all(v)} for rw in per_run]
        if any(misses):
            cells = "   ".join(", ".join(f"{k[:-5]} {sum(v)}/{len(v)}" for k, v in rw.items() if k.endswith("_hits"))
                               + (f" (taken for {', '.join(rw['taken_for'])})" if "taken_for" in rw else "")
                               for rw in per_run)
            print(f"  {row['prompt']:36s} {cells}")
    print("\nmeasured materials missed (dE per seed, kind right):")
    for i, row in enumerate(reports[names[0]]["measured_report"]["rows"]):
        per_run = [reports[n]["measured_report"]["rows"][i] for n in names]
        if not all(all(rw["hits"]) for rw in per_run):
            cells = "   ".join(f"{'/'.join(f'{d:.0f}' for d in rw['delta_e'])} {sum(rw['kind_hits'])}/{len(rw['hits'])}"
                               for rw in per_run)
            print(f"  {row['prompt']:36s} {row['entry']:16s} {cells}")
    if args.json:
        plain = lambda v: v.item() if hasattr(v, "item") else str(v)  # noqa: E731  (numpy scalars)
        Path(args.json).write_text(json.dumps(reports, indent=1, default=plain) + "\n")
    family_kept = all(reports[f"{m} priors on"]["family"] >= reports[f"{m} priors off"]["family"]
                      for m in args.models if {"on", "off"} <= set(args.priors))
    if not family_kept:
        print("family share below priors off: MISSED")
    return 0 if all_met and family_kept else 1


if __name__ == "__main__":
    sys.exit(main())
