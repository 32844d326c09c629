"""Figures of materials made from a real material's own pixels: photo materials and image prompts.

Photo materials (`MaterialRequest.photo`): the real material's diffuse map is the photo; the
generated normal and roughness are compared with the scan's own. Two baselines a studio would
otherwise reach for: a flat normal map, and a luminance-height normal (the photo's blurred
luminance taken as height, Sobel slopes at one fixed strength chosen on procedural materials,
never on the scans) with a constant roughness (the scan's own mean: the strictest constant).

Image prompts (`MaterialRequest.image`): the real material's diffuse map is the reference; the
result's palette is compared with the reference's (CIE76 delta E) and its rendered edges with the
reference's sketch (edge F1), against a result without the image.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np

from matfuse_usd.palette_sketch import extract_palette, extract_sketch
from matfuse_usd.maps import MaterialMaps
from matfuse_usd.request import MaterialRequest, read_inputs

from .metrics import at_size, edge_f1, palette_delta_e, preview_render, rmse, round_trip

HEIGHT_BLUR = 2.0  # px at 256^2: the luminance-height baseline's blur (sigma)
STRENGTHS = (0.5, 1, 2, 4, 8, 16, 32)  # the baseline's Sobel strengths tried on procedural materials


def angular_error(normal: np.ndarray, truth: np.ndarray) -> float:
    """Mean angle in degrees between two encoded (n * 0.5 + 0.5) normal maps, (H, W, 3) each."""
    a, b = (np.asarray(n, np.float64) * 2 - 1 for n in (normal, truth))
    a /= np.linalg.norm(a, axis=2, keepdims=True)
    b /= np.linalg.norm(b, axis=2, keepdims=True)
    return float(np.degrees(np.arccos(np.clip((a * b).sum(axis=2), -1, 1))).mean())


def luminance_normal(diffuse: np.ndarray, strength: float, blur: float = HEIGHT_BLUR) -> np.ndarray:
    """The classic photo-to-normal trick: blurred luminance as height, Sobel slopes times
    `strength`, OpenGL +Y up; (H, W, 3) encoded. Wraps around (the photos tile)."""
    grey = (np.asarray(diffuse, np.float32)[..., :3] @ np.array([0.2126, 0.7152, 0.0722], np.float32))
    sigma = blur * grey.shape[0] / 256
    pad = int(3 * sigma) + 2  # OpenCV's filters cannot wrap: pad with the other side, filter, crop
    padded = np.pad(grey, pad, mode="wrap")
    height = cv2.GaussianBlur(padded, (0, 0), sigma)
    gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3)[pad:-pad, pad:-pad] / 8
    gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3)[pad:-pad, pad:-pad] / 8  # rows go down, +Y is up
    n = np.stack([-gx * strength, gy * strength, np.ones_like(grey)], axis=2)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return (n * 0.5 + 0.5).astype(np.float32)


def fit_luminance_strength(materials: list[MaterialMaps]) -> float:
    """The one strength of `luminance_normal` with the least mean angular error on `materials`
    (procedural ones: the scans are only measured)."""
    errors = [np.mean([angular_error(luminance_normal(m.diffuse, s), m.normal) for m in materials]) for s in STRENGTHS]
    return float(STRENGTHS[int(np.argmin(errors))])


def photo_figures(pipe, materials: list[MaterialMaps], strength: float, seeds: int = 1, size: int | None = None,
                  **settings) -> list[dict]:
    """Per material: the photo material's normal angular error and roughness RMSE (mean over
    `seeds`) beside the baselines'. `size`: the maps' size (default the material's own)."""
    from matfuse_usd.textures import write_image
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, m in enumerate(materials):
            m = at_size(m, size) if size else m
            path = write_image(Path(tmp) / f"photo_{i}.png", m.diffuse, fmt="png16")
            requests = [MaterialRequest(photo=str(path), resolution=m.resolution[0], tileable=False, seed=s,
                                        **settings) for s in range(seeds)]
            made = pipe(requests, [read_inputs(r) for r in requests], progress=False)
            flat = np.broadcast_to(np.float32([0.5, 0.5, 1.0]), m.normal.shape)
            vq_made = round_trip(pipe.model.vq, m)  # what the VQ alone gives back of the scan: a ceiling
            out.append({
                "normal_angular_error": float(np.mean([angular_error(g.normal, m.normal) for g in made])),
                "normal_angular_error_flat": angular_error(flat, m.normal),
                "normal_angular_error_luminance": angular_error(luminance_normal(m.diffuse, strength), m.normal),
                "normal_angular_error_vq_round_trip": angular_error(vq_made.normal, m.normal),
                "roughness_rmse": float(np.mean([rmse(g.roughness, m.roughness) for g in made])),
                "roughness_rmse_constant": rmse(np.full_like(m.roughness, m.roughness.mean()), m.roughness),
                "roughness_rmse_vq_round_trip": rmse(vq_made.roughness, m.roughness),
                "diffuse_kept_exactly": bool(all(np.abs(g.diffuse - m.diffuse).max() < 1 / 65535 for g in made)),
            })
    return out


def photo_route_figures(pipe, materials: list[MaterialMaps], size: int, seeds: int = 1, **settings) -> list[dict]:
    """The two routes to a photo material larger than the model's native size, per material (mean
    over `seeds`): `native`, the maps laid out with the photo at the native size and brought up by
    the detail pass, the photo kept at `size` (the pipeline's way), and `full`, one inpainting pass
    at `size` (`pipe.photo_full_size`). Normal angular error, roughness RMSE and seconds per
    material, against the real material resampled to `size`."""
    import time

    from matfuse_usd.textures import write_image
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, m in enumerate(materials):
            big = at_size(m, size)
            path = write_image(Path(tmp) / f"photo_{i}.png", big.diffuse, fmt="png16")
            row: dict[str, list[float]] = {}
            for name, full_size in (("full", True), ("native", False)):
                pipe.photo_full_size = full_size
                try:
                    for s in range(seeds):
                        start = time.perf_counter()
                        request = MaterialRequest(photo=str(path), resolution=size, tileable=False, seed=s,
                                                  **settings)
                        made = pipe(request, read_inputs(request), progress=False)
                        row.setdefault(f"seconds_{name}", []).append(time.perf_counter() - start)
                        row.setdefault(f"normal_angular_error_{name}", []).append(angular_error(made.normal, big.normal))
                        row.setdefault(f"roughness_rmse_{name}", []).append(rmse(made.roughness, big.roughness))
                finally:
                    pipe.photo_full_size = False
            out.append({k: float(np.mean(v)) for k, v in row.items()})
    return out


def image_prompt_figures(pipe, materials: list[MaterialMaps], sketches: list[np.ndarray], seeds: int = 1,
                         **settings) -> dict:
    """Mean over materials and seeds: palette delta E of the result against the reference's palette,
    and edge F1 of its render against the reference's sketch, for each image mode and without image."""
    from matfuse_usd.textures import write_image
    size = materials[0].resolution[0]
    figures: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (m, sketch) in enumerate(zip(materials, sketches)):
            path = str(write_image(Path(tmp) / f"reference_{i}.png", m.diffuse))
            palette = extract_palette(m.diffuse)
            runs = {"full": dict(image=path), "embedding": dict(image=path, image_mode="embedding"),
                    "unconditional": {}}
            for name, extra in runs.items():  # each material its own seeds, so no-image samples differ too
                requests = [MaterialRequest(resolution=size, seed=i * seeds + s, **extra, **settings)
                            for s in range(seeds)]
                made = pipe(requests, [read_inputs(r) for r in requests], progress=False)
                figures.setdefault(f"palette_delta_e_{name}", []).extend(palette_delta_e(palette, g.diffuse)
                                                                          for g in made)
                figures.setdefault(f"sketch_edge_f1_{name}", []).extend(edge_f1(sketch, extract_sketch(preview_render(g)))
                                                                         for g in made)
    return {k: float(np.mean(v)) for k, v in figures.items()}
