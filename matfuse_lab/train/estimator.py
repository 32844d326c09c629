"""Train the photo -> maps estimator (model/estimator.py) on real scans, resumably.

    python -m matfuse_lab.train.estimator --real ../shared/fixtures/real-pbr --out runs/estimator \
        [--hold-out 0/4] [--steps 6000] [--minutes 60]

`--hold-out K/N` leaves fold K of N out (whole families, lab/data/real_pbr.py: family_folds) and
scores it when done (lab/evaluate_estimator.py); without it every material trains (the model to
ship). The run folder holds `state.pt` (written atomically every `--save-every` steps; a rerun
resumes from it), `losses.csv` and, at the end, `model/` (config and weights).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from matfuse_usd.model.estimator import EstimatorConfig, MapEstimator
from ..data.real_pbr import family_folds, load_real_pbr, procedural_material, sample_crop
from .common import LossLog, load_state, save_state


def batch(materials, rng, size: int, count: int, zoom: float, procedural=(), share: float = 0.0
          ) -> dict[str, torch.Tensor]:
    """`count` crops, each from a random real material, or with chance `share` a procedural one."""
    def pick():
        pool = procedural if procedural and rng.random() < share else materials
        return pool[int(rng.integers(len(pool)))]
    crops = [sample_crop(pick(), rng, size, zoom) for _ in range(count)]
    out = {k: torch.from_numpy(np.stack([c[k] for c in crops])) for k in crops[0] if k != "has_height"}
    out = {k: v.permute(0, 3, 1, 2).float() for k, v in out.items()}
    out["has_height"] = torch.tensor([c["has_height"] for c in crops]).float()
    return out


def losses(model: MapEstimator, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = model(b["color"])
    # the chord |n - truth| is the angle (radians) for small angles: the figure judged, and unlike
    # 1 - cos (the angle squared over 2) it does not let a near-flat answer off lightly
    chord = ((out["normal"] - b["normal"]).pow(2).sum(dim=1) + 1e-8).sqrt()
    height = (out["height"] - out["height"].mean(dim=(2, 3), keepdim=True))
    height = height / height.std(dim=(2, 3), keepdim=True).clamp_min(1e-3)
    height_l1 = ((height - b["height"]).abs().mean(dim=(1, 2, 3)) * b["has_height"]).sum() / b["has_height"].sum().clamp_min(1)
    parts = {"normal": chord.mean(), "roughness": (out["roughness"] - b["roughness"]).abs().mean(),
             "metalness": F.binary_cross_entropy(out["metalness"], b["metalness"].clamp(0, 1)),
             "height": height_l1}
    parts["total"] = 2 * parts["normal"] + parts["roughness"] + 0.3 * parts["metalness"] + 0.1 * parts["height"]
    return parts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--real", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--hold-out", default="", help="K/N: leave fold K of N out and score it")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--minutes", type=float, default=0, help="stop (and write the model) after this long")
    p.add_argument("--batch", type=int, default=12)
    p.add_argument("--crop", type=int, default=128)
    p.add_argument("--zoom", type=float, default=1.5, help="crops span crop to zoom x crop scan pixels")
    p.add_argument("--procedural", type=float, default=0.0, help="share of crops from procedural materials")
    p.add_argument("--procedural-count", type=int, default=300, help="procedural materials in the pool")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--widths", default="16,32,64,96")
    p.add_argument("--save-every", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    run = Path(args.out)
    materials = load_real_pbr(args.real)
    held = []
    if args.hold_out:
        k, n = (int(v) for v in args.hold_out.split("/"))
        held = family_folds(materials, n)[k]
    train = [m for m in materials if m.name not in held]
    procedural = [procedural_material(10_000 + i) for i in range(args.procedural_count)] if args.procedural else []
    config = EstimatorConfig(widths=tuple(int(w) for w in args.widths.split(",")))
    model = MapEstimator(config)
    optimiser = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    state = load_state(run / "state.pt")
    step, rng = 0, np.random.default_rng(args.seed)
    if state is not None:
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        step = state["step"]
        rng = np.random.default_rng([args.seed, step])  # a resumed run draws new crops, not the first ones again
    log = LossLog(run, start_step=step)
    end = time.monotonic() + 60 * args.minutes if args.minutes else None
    while step < args.steps and (end is None or time.monotonic() < end):
        lr = float(args.lr * min(1.0, (step + 1) / 200) * 0.5 * (1 + np.cos(np.pi * step / args.steps)))  # cosine
        for group in optimiser.param_groups:
            group["lr"] = lr
        parts = losses(model, batch(train, rng, args.crop, args.batch, args.zoom, procedural, args.procedural))
        optimiser.zero_grad(set_to_none=True)
        parts["total"].backward()
        optimiser.step()
        step += 1
        if step % 20 == 0:
            log.write(step, {k: float(v.detach()) for k, v in parts.items()})
        if step % args.save_every == 0 or step == args.steps:
            save_state(run / "state.pt", {"model": model.state_dict(), "optimiser": optimiser.state_dict(),
                                          "step": step, "held_out": held, "widths": list(config.widths)})
    save_state(run / "state.pt", {"model": model.state_dict(), "optimiser": optimiser.state_dict(), "step": step,
                                  "held_out": held, "widths": list(config.widths)})
    model.eval().save(run / "model")
    if held:
        from ..evaluate_estimator import evaluate_estimator
        report = evaluate_estimator(model, [m for m in materials if m.name in held], train)
        (run / "held_out.json").write_text(json.dumps(report, indent=1) + "\n")
        print(json.dumps(report["summary"], indent=1))
    print(f"step {step}: model in {run / 'model'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
