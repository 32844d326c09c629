"""`python -m matfuse_lab eval`: the shipped model's figures on held-out procedural materials.

- VQ round trip: per-map RMSE (in [0, 1] units) beside three references on the same inputs:
  each image's mean colour (the trivial floor), and a 1 px and a 2 px Gaussian blur; render RMSE.
- Palette adherence: mean CIE76 delta E between the requested palette (a held-out material's diffuse
  colours) and the palette extracted from the generated diffuse, colours matched by the Hungarian
  assignment; beside it, the same figure for the held-out material itself (the extractor's own
  spread) and for its VQ round trip (about the best a diffusion model can do through this VQ).
- Sketch adherence: edge F1 (2 px tolerance) between the sketch and Canny edges of a render;
  beside it, the held-out material's own figure (the sketch came from a render under other light).
- Text adherence: accuracy of a family classifier (trained here on procedural maps and blurs) on materials
  generated from family prompts.
- `--real FOLDER`: the VQ figures, and the palette and sketch figures, on a folder of real materials
  in the official layout (one folder per material: diffuse, normal, roughness, specular, optionally
  sketch.png), at the model's native size. Real materials have no family labels, so no text figure.
  Also there: each real material's diffuse as a photo material and as an image prompt
  (`evaluate_reference.py`).
- Prompts as artists type them (`evaluate_prompts.py`): family, colour word, metal and adjective.
Each conditional figure stands next to the same figure for unconditional samples, and the text
figure next to the classifier's accuracy on held-out materials and on their VQ round trips.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch
from skimage.color import rgb2lab

from matfuse_usd.palette_sketch import extract_palette, extract_sketch
from .data.families import FAMILIES
from .data.procedural import FAMILY_NAMES, generate
from .evaluate_prompts import evaluate_prompts
from .metrics import at_size, blur, blur_maps, edge_f1, palette_delta_e, preview_render, rmse, round_trip  # noqa: F401 (also the benchmarks')
from .evaluate_reference import fit_luminance_strength, image_prompt_figures, photo_figures
from matfuse_usd.maps import MAP_NAMES, MaterialMaps
from matfuse_usd.request import MaterialRequest, read_inputs

HELD_OUT_SEED = 1_000_000  # training uses seeds far below this
GENERATION_SEED = HELD_OUT_SEED + 10_000  # the materials whose palettes and sketches the generation figures request


def held_out_materials(count: int, size: int = 256, seed: int = GENERATION_SEED) -> list:
    """The eval's held-out procedural samples (benchmarks use the same ones)."""
    return [generate(s, size) for s in range(seed, seed + count)]


def palette_requests(samples, **settings) -> list[MaterialRequest]:
    """One request per sample for its own palette, seeded by its index."""
    return [MaterialRequest(palette=tuple(map(tuple, s.palette)), seed=i, **settings) for i, s in enumerate(samples)]


@torch.no_grad()
def evaluate_vq(vq, count: int = 32, size: int = 256, seed: int = HELD_OUT_SEED) -> dict:
    return vq_figures(vq, (generate(s, size).maps for s in range(seed, seed + count)))


@torch.no_grad()
def vq_figures(vq, materials) -> dict:
    """Per map: the VQ round trip's RMSE beside the mean-colour floor and 1 px / 2 px blurs; render RMSE."""
    rows = {name: {"vq": [], "mean_colour": [], "blur_1px": [], "blur_2px": []} for name in MAP_NAMES}
    renders = []
    for maps in materials:
        recon = round_trip(vq, maps)
        for name in MAP_NAMES:
            x, y = getattr(maps, name), getattr(recon, name)
            rows[name]["vq"].append(rmse(x, y))
            rows[name]["mean_colour"].append(rmse(x, x.mean(axis=(0, 1), keepdims=True)))
            rows[name]["blur_1px"].append(rmse(x, blur(x, 1.0)))
            rows[name]["blur_2px"].append(rmse(x, blur(x, 2.0)))
        renders.append(rmse(preview_render(maps), preview_render(recon)))
    out = {name: {k: float(np.mean(v)) for k, v in r.items()} for name, r in rows.items()}
    out["render"] = float(np.mean(renders))
    return out


class FamilyClassifier:
    """Logistic regression on structure (radial spectrum of each map) and colour.

    Trained on each procedural material and on 1, 2 and 3 px blurs of it: any f = 8 autoencoder
    loses the finest detail, and a classifier trained on sharp maps alone recognised only 27 % of
    VQ round trips of held-out materials (100 % of the materials themselves)."""

    def __init__(self, train_per_family: int = 24, size: int = 256, seed: int = HELD_OUT_SEED + 50_000,
                 blur_sigmas: tuple[float, ...] = (0, 1, 2, 3)):
        from sklearn.linear_model import LogisticRegression
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
        x, y = [], []
        for f, family in enumerate(FAMILY_NAMES):
            for k in range(train_per_family):
                maps = generate(seed + f * 1000 + k, size, family=family).maps
                for sigma in blur_sigmas:
                    x.append(self.features(blur_maps(maps, sigma)))
                    y.append(f)
        self.model = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000, C=0.5)).fit(x, y)

    @staticmethod
    def features(maps: MaterialMaps) -> np.ndarray:
        feats = []
        for name in MAP_NAMES:
            img = getattr(maps, name).mean(axis=2)
            spec = np.abs(np.fft.fftshift(np.fft.fft2(img - img.mean())))
            h, w = spec.shape
            yy, xx = np.mgrid[0:h, 0:w]
            r = np.hypot(yy - h / 2, xx - w / 2)
            bins = np.histogram(r, bins=16, range=(1, h / 2), weights=spec)[0] / (np.histogram(r, 16, (1, h / 2))[0] + 1)
            feats += [np.log1p(bins), [img.mean(), img.std()]]
        feats.append(rgb2lab(maps.diffuse.reshape(1, -1, 3)).reshape(-1, 3).mean(0) / 50)
        return np.concatenate([np.ravel(f) for f in feats])

    def predict(self, maps: MaterialMaps) -> int:
        return int(self.model.predict([self.features(maps)])[0])


def family_prompt(family: str) -> str:
    rng = np.random.default_rng(0)
    return FAMILIES[family](rng, 32).noun


def evaluate_generation(pipe, count: int = 12, steps: int = 25, guidance: float = 5.0, size: int = 256,
                        seed: int = GENERATION_SEED, per_family: int = 2, sampler: str = "ddim",
                        classifier: "FamilyClassifier | None" = None) -> dict:
    samples = held_out_materials(count, size, seed)

    def run(requests):
        return pipe(requests, [read_inputs(r) for r in requests], progress=False)

    base = dict(resolution=size, steps=steps, guidance_scale=guidance, sampler=sampler)
    pal_req = palette_requests(samples, **base)
    unc_req = [MaterialRequest(seed=i, **base) for i in range(count)]
    pal_out, unc_out = run(pal_req), run(unc_req)
    palette = [palette_delta_e(s.palette, m.diffuse) for s, m in zip(samples, pal_out)]
    palette_unc = [palette_delta_e(s.palette, m.diffuse) for s, m in zip(samples, unc_out)]
    palette_truth = [palette_delta_e(s.palette, s.maps.diffuse) for s in samples]
    palette_vq = [palette_delta_e(s.palette, round_trip(pipe.model.vq, s.maps).diffuse) for s in samples]

    import tempfile
    from matfuse_usd.textures import write_image
    with tempfile.TemporaryDirectory() as tmp:
        sk_req = []
        for i, s in enumerate(samples):
            path = Path(tmp) / f"sketch_{i}.png"
            write_image(path, s.sketch)
            sk_req.append(MaterialRequest(sketch=str(path), seed=i, **base))
        sk_out = run(sk_req)
    sketch = [edge_f1(s.sketch, extract_sketch(preview_render(m))) for s, m in zip(samples, sk_out)]
    sketch_unc = [edge_f1(s.sketch, extract_sketch(preview_render(m))) for s, m in zip(samples, unc_out)]
    sketch_truth = [edge_f1(s.sketch, extract_sketch(preview_render(s.maps))) for s in samples]

    classifier = classifier or FamilyClassifier(size=size)
    text_req, labels = [], []
    for f, family in enumerate(FAMILY_NAMES):
        for k in range(per_family):
            text_req.append(MaterialRequest(prompt=family_prompt(family), seed=100 + k, **base))
            labels.append(f)
    text_out = run(text_req)
    unc_text = run([MaterialRequest(seed=100 + k, **base) for k in range(per_family)])
    text_acc = float(np.mean([classifier.predict(m) == y for m, y in zip(text_out, labels)]))
    # Unconditional: the same unprompted samples scored against every family label.
    text_unc = float(np.mean([classifier.predict(m) == y for m in unc_text for y in range(len(FAMILY_NAMES))]))
    held = [generate(HELD_OUT_SEED + 90_000 + k, size) for k in range(len(FAMILY_NAMES) * 2)]
    held_labels = [FAMILY_NAMES.index(h.family) for h in held]
    classifier_acc = float(np.mean([classifier.predict(h.maps) == y for h, y in zip(held, held_labels)]))
    # About the most a diffusion model can score through this VQ: the classifier on its round trips.
    round_trips = [round_trip(pipe.model.vq, h.maps) for h in held]
    classifier_vq_acc = float(np.mean([classifier.predict(m) == y for m, y in zip(round_trips, held_labels)]))
    return {"palette_delta_e": float(np.mean(palette)), "palette_delta_e_unconditional": float(np.mean(palette_unc)),
            "palette_delta_e_ground_truth": float(np.mean(palette_truth)),
            "palette_delta_e_vq_round_trip": float(np.mean(palette_vq)),
            "sketch_edge_f1": float(np.mean(sketch)), "sketch_edge_f1_unconditional": float(np.mean(sketch_unc)),
            "sketch_edge_f1_ground_truth": float(np.mean(sketch_truth)),
            "text_family_accuracy": text_acc, "text_family_accuracy_unconditional": text_unc,
            "classifier_accuracy_on_procedural": classifier_acc,
            "classifier_accuracy_on_vq_round_trip": classifier_vq_acc, "samples": count, "steps": steps,
            "sampler": sampler, "guidance": guidance}


def real_materials(folder: str | Path) -> list[Path]:
    """The material folders under `folder` (or `folder` itself): those holding the four maps."""
    from matfuse_usd.textures import TextureError, find_map_files
    folder = Path(folder)
    found = []
    for candidate in [folder, *sorted(p for p in folder.iterdir() if p.is_dir())] if folder.is_dir() else []:
        try:
            find_map_files(candidate)
            found.append(candidate)
        except TextureError:
            continue
    if not found:
        raise FileNotFoundError(f"{folder}: no material folders (diffuse, normal, roughness and specular maps)")
    return found


def real_sketch(folder: Path, maps: MaterialMaps) -> np.ndarray:
    """The sketch condition of a real material, (H, W) in {0, 1} at its maps' size: the folder's own
    sketch.png, else the edges of its render."""
    from matfuse_usd.textures import read_image
    own = folder / "sketch.png"
    if not own.is_file():
        return (extract_sketch(preview_render(maps)) > 0.5).astype(np.float32)
    height, width = maps.resolution
    sketch = cv2.resize(read_image(own)[..., 0], (width, height), interpolation=cv2.INTER_NEAREST)
    return (sketch > 0.5).astype(np.float32)


def evaluate_real(pipe, folder: str | Path, steps: int = 25, guidance: float = 5.0, sampler: str = "ddim") -> dict:
    """The VQ, palette and sketch figures on real materials (see the module's docstring)."""
    import tempfile

    from matfuse_usd.textures import read_maps, write_image
    folders = real_materials(folder)
    size = pipe.model.config.resolution
    materials = [at_size(read_maps(f), size) for f in folders]
    report = {"materials": [f.name for f in folders], "size": size,
              "vq": vq_figures(pipe.model.vq.cpu().float(), materials)}
    pipe.model.to(pipe.device)
    base = dict(resolution=size, steps=steps, guidance_scale=guidance, sampler=sampler)
    palettes = [extract_palette(m.diffuse) for m in materials]
    with tempfile.TemporaryDirectory() as tmp:
        sketches, requests = [], []
        for i, (f, m) in enumerate(zip(folders, materials)):
            sketches.append(real_sketch(f, m))
            write_image(Path(tmp) / f"sketch_{i}.png", sketches[-1])
            requests += [MaterialRequest(palette=tuple(map(tuple, palettes[i])), seed=i, **base),
                         MaterialRequest(sketch=str(Path(tmp) / f"sketch_{i}.png"), seed=i, **base),
                         MaterialRequest(seed=i, **base)]
        out = pipe(requests, [read_inputs(r) for r in requests], progress=False)
    by_palette, by_sketch, unconditional = out[0::3], out[1::3], out[2::3]
    figures = {
        "palette_delta_e": [palette_delta_e(p, g.diffuse) for p, g in zip(palettes, by_palette)],
        "palette_delta_e_unconditional": [palette_delta_e(p, g.diffuse) for p, g in zip(palettes, unconditional)],
        "palette_delta_e_vq_round_trip": [palette_delta_e(p, round_trip(pipe.model.vq, m).diffuse)
                                          for p, m in zip(palettes, materials)],
        "sketch_edge_f1": [edge_f1(k, extract_sketch(preview_render(g))) for k, g in zip(sketches, by_sketch)],
        "sketch_edge_f1_unconditional": [edge_f1(k, extract_sketch(preview_render(g))) for k, g in zip(sketches, unconditional)],
        "sketch_edge_f1_ground_truth": [edge_f1(k, extract_sketch(preview_render(m))) for k, m in zip(sketches, materials)],
    }
    report["generation"] = {k: float(np.mean(v)) for k, v in figures.items()}
    report["generation"].update(steps=steps, sampler=sampler, guidance=guidance)
    settings = dict(steps=steps, sampler=sampler, guidance_scale=guidance)
    strength = fit_luminance_strength([s.maps for s in held_out_materials(24, size)])
    report["photo"] = {"luminance_strength": strength, "materials": dict(zip(
        report["materials"], photo_figures(pipe, materials, strength, **settings)))}
    report["image_prompt"] = image_prompt_figures(pipe, materials, sketches, **settings)
    return report


def evaluate(model_folder: str, out: str | Path | None = None, vq_count: int = 32, count: int = 12,
             steps: int = 25, device: str = "auto", sampler: str = "ddim", backend: str = "auto",
             feature_cache: int = 0, dtype: str = "fp32", real: str | Path | None = None,
             real_only: bool = False) -> dict:
    """The procedural figures, and with `real` those of a folder of real materials (`real_only`:
    those alone)."""
    from matfuse_usd.model.pipeline import MatFusePipeline
    pipe = MatFusePipeline.from_pretrained(model_folder, device=device, backend=backend, feature_cache=feature_cache,
                                           dtype=dtype)
    report = {"model": str(model_folder)}
    if not real_only:
        report["vq"] = evaluate_vq(pipe.model.vq.cpu().float(), vq_count)
        pipe.model.to(pipe.device)
        classifier = FamilyClassifier(size=pipe.model.config.resolution)
        report["generation"] = evaluate_generation(pipe, count=count, steps=steps, sampler=sampler,
                                                   size=pipe.model.config.resolution, classifier=classifier)
        report["generation"].update(backend=pipe.unet_backend, feature_cache=pipe.feature_cache, dtype=pipe.precision)
        report["prompts"] = evaluate_prompts(pipe, classifier, size=pipe.model.config.resolution, steps=steps,
                                             sampler=sampler)
    if real is not None:
        report["real"] = {"folder": str(real), **evaluate_real(pipe, real, steps=steps, sampler=sampler)}
    if out:
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    return report
