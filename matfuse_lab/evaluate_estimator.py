"""The photo -> maps estimator on held-out real scans, per family, against the guesses a studio would make.

Per material, from its colour map alone: the estimated normal's mean angular error beside a flat
normal's and the best luminance-height normal's (its one strength fitted on the training scans),
and the estimated roughness's RMSE beside one constant (the training scans' mean roughness).
"""

from __future__ import annotations

import numpy as np
import torch

from matfuse_usd.model.estimator import MapEstimator
from .evaluate_reference import STRENGTHS, angular_error, luminance_normal
from .metrics import rmse


@torch.no_grad()
def estimate(model: MapEstimator, color: np.ndarray) -> dict[str, np.ndarray]:
    """(H, W, 3) sRGB (sides a multiple of the model's) -> {"normal": encoded (H, W, 3), "roughness": (H, W, 1), ...}."""
    out = model(torch.from_numpy(np.ascontiguousarray(color)).permute(2, 0, 1)[None].float())
    maps = {k: v[0].permute(1, 2, 0).numpy() for k, v in out.items()}
    maps["normal"] = maps["normal"] * 0.5 + 0.5
    return maps


def evaluate_estimator(model: MapEstimator, held_out: list, train: list) -> dict:
    model.eval()
    encode = lambda n: n * 0.5 + 0.5  # noqa: E731  (unit vectors -> encoded)
    strength = float(STRENGTHS[int(np.argmin([np.mean([angular_error(luminance_normal(m.color, s), encode(m.normal))
                                                       for m in train]) for s in STRENGTHS]))])
    constant = float(np.mean([m.roughness.mean() for m in train]))
    rows = []
    for m in held_out:
        got, truth = estimate(model, m.color), encode(m.normal)
        flat = np.broadcast_to(np.float32([0.5, 0.5, 1.0]), truth.shape)
        rows.append({"material": m.name, "family": m.family,
                     "normal": angular_error(got["normal"], truth), "flat": angular_error(flat, truth),
                     "luminance": angular_error(luminance_normal(m.color, strength), truth),
                     "roughness": rmse(got["roughness"], m.roughness), "constant": rmse(constant, m.roughness)})
    normal_ratio = [r["normal"] / min(r["flat"], r["luminance"]) for r in rows]
    rough_ratio = [r["roughness"] / max(r["constant"], 1e-6) for r in rows]
    families = sorted({r["family"] for r in rows})
    summary = {"materials": len(rows), "luminance_strength": strength, "roughness_constant": constant,
               "median_normal_ratio": float(np.median(normal_ratio)), "median_roughness_ratio": float(np.median(rough_ratio)),
               "per_family": {f: {k: float(np.mean([r[k] for r in rows if r["family"] == f]))
                                  for k in ("normal", "flat", "luminance", "roughness", "constant")} for f in families}}
    return {"summary": summary, "rows": rows}
