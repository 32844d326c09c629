"""Prompts that name a measured material, scored against the Physically Based database.

For each prompt the database entry it names is given with it (not read from the prompt, so the
figure also judges the prompt reader). A sample holds when:
- its mean colour is within `MAX_DELTA_E` (CIE76, Lab D65) of the measured one: a dielectric's
  mean diffuse against its albedo, a metal's mean specular against its F0 (both linear sRGB);
- its specular is of the right kind: a metal's diffuse is dark (mean linear luminance below
  `METAL_DIFFUSE`) and its specular bright (above `METAL_SPECULAR`); a dielectric's specular is grey
  (chroma below `GREY_CHROMA`) and dim (mean linear below `DIELECTRIC_SPECULAR`).
"""

from __future__ import annotations

import numpy as np
from skimage.color import rgb2lab

from matfuse_usd.maps import MaterialMaps, linear_to_srgb, srgb_to_linear
from matfuse_usd.priors.lexicon import database
from matfuse_usd.request import MaterialRequest

MAX_DELTA_E = 20.0
METAL_DIFFUSE, METAL_SPECULAR = 0.05, 0.3  # mean linear luminance
GREY_CHROMA, DIELECTRIC_SPECULAR = 5.0, 0.1

# (prompt, database entry), phrased as artists type them.
MEASURED = (
    ("polished gold", "Gold"), ("gold leaf", "Gold"), ("brushed gold plate", "Gold"), ("gold metal plates", "Gold"),
    ("gold foil", "Gold"), ("copper sheet", "Copper"), ("polished copper", "Copper"),
    ("copper metal plates", "Copper"), ("hammered copper", "Copper"), ("brass plate", "Brass"),
    ("brushed brass", "Brass"), ("polished brass", "Brass"), ("stainless steel", "Stainless Steel"),
    ("brushed stainless steel", "Stainless Steel"), ("brushed steel", "Stainless Steel"),
    ("steel plates", "Stainless Steel"), ("polished steel plates", "Stainless Steel"), ("cast iron", "Iron"),
    ("iron plates", "Iron"), ("wrought iron", "Iron"), ("galvanized steel", "Zinc"),
    ("galvanized steel corrugated sheet", "Zinc"), ("zinc sheet", "Zinc"), ("chrome", "Chromium"),
    ("chrome metal", "Chromium"), ("polished aluminium", "Aluminum"), ("brushed aluminum panel", "Aluminum"),
    ("aluminium sheet", "Aluminum"), ("silver", "Silver"), ("polished silver", "Silver"),
    ("silver metal plates", "Silver"), ("titanium", "Titanium"), ("platinum", "Platinum"), ("nickel", "Nickel"),
    ("snow", "Snow"), ("fresh snow", "Snow"), ("snow covered ground", "Snow"), ("terracotta", "Terracotta"),
    ("terracotta roof tiles", "Terracotta"), ("terracotta floor tiles", "Terracotta"),
    ("beach sand", "Sand"), ("desert sand dunes", "Sand"), ("sand", "Sand"), ("wet sand", "Sand"),
    ("brick wall", "Brick"), ("old brick wall", "Brick"), ("brickwork", "Brick"), ("weathered bricks", "Brick"),
    ("concrete", "Concrete"), ("smooth concrete", "Concrete"), ("concrete floor", "Concrete"),
    ("cement wall", "Concrete"), ("marble", "Marble"), ("marble floor", "Marble"),
    ("polished marble tiles", "Marble"), ("asphalt", "Asphalt (Fresh)"), ("road asphalt", "Asphalt (Fresh)"),
    ("fresh tarmac", "Asphalt (Fresh)"), ("tire rubber", "Tire"), ("rubber mat", "Tire"),
    ("charcoal", "Charcoal"), ("cardboard", "Cardboard"), ("corrugated cardboard", "Cardboard"),
    ("chalkboard", "Blackboard"), ("grass", "Grass"), ("lawn", "Grass"), ("porcelain", "Porcelain"),
    ("bone", "Bone"), ("chocolate", "Chocolate"),
)


def _lab(linear_rgb) -> np.ndarray:
    return rgb2lab(linear_to_srgb(np.asarray(linear_rgb)).reshape(1, 1, 3))[0, 0]


def _luminance(linear: np.ndarray) -> float:
    return float((linear.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])).mean())


def measured_scores(maps: MaterialMaps, entry: str) -> dict:
    """ΔE of the sample's mean albedo (dielectric) or F0 (metal) to the entry's, and whether its
    specular is of the entry's kind."""
    material = database()[entry]
    diffuse, specular = srgb_to_linear(maps.diffuse), srgb_to_linear(maps.specular)
    if material.metal:
        got, want = specular.reshape(-1, 3).mean(axis=0), material.f0
        kind = _luminance(diffuse) < METAL_DIFFUSE and _luminance(specular) > METAL_SPECULAR
    else:
        got, want = diffuse.reshape(-1, 3).mean(axis=0), material.albedo
        lab = _lab(specular.reshape(-1, 3).mean(axis=0))
        kind = float(np.hypot(lab[1], lab[2])) < GREY_CHROMA and float(specular.mean()) < DIELECTRIC_SPECULAR
    delta_e = float(np.linalg.norm(_lab(got) - _lab(want)))
    return {"delta_e": delta_e, "kind": bool(kind), "hit": bool(kind and delta_e <= MAX_DELTA_E)}


def evaluate_measured(pipe, seeds: int = 2, size: int = 256, prompts=MEASURED, **settings) -> dict:
    """Share of samples (seeds 200..) with the measured colour and the right specular kind; one row per prompt."""
    made = pipe([MaterialRequest(prompt=text, seed=200 + s, resolution=size, **settings)
                 for text, _ in prompts for s in range(seeds)], progress=False)
    rows = []
    for i, (text, entry) in enumerate(prompts):
        scores = [measured_scores(maps, entry) for maps in made[i * seeds:(i + 1) * seeds]]
        rows.append({"prompt": text, "entry": entry, "delta_e": [round(s["delta_e"], 1) for s in scores],
                     "kind_hits": [s["kind"] for s in scores], "hits": [s["hit"] for s in scores]})
    hits = [h for row in rows for h in row["hits"]]
    kinds = [h for row in rows for h in row["kind_hits"]]
    return {"measured": float(np.mean(hits)), "kind": float(np.mean(kinds)),
            "median_delta_e": float(np.median([d for row in rows for d in row["delta_e"]])),
            "prompts": len(prompts), "seeds": seeds, "rows": rows}
