"""The evaluation's measures on procedural materials, where the right answer is known."""

import numpy as np
import pytest

from matfuse_lab.data.procedural import FAMILY_NAMES, generate
from matfuse_lab.evaluate import FamilyClassifier, blur_maps, edge_f1, palette_delta_e

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_palette_delta_e_separates_a_material_from_another():
    bricks, marble = generate(3, 128, family="bricks"), generate(4, 128, family="marble")
    assert palette_delta_e(bricks.palette, bricks.maps.diffuse) < 3.0  # the palette is the diffuse map's colours
    assert palette_delta_e(bricks.palette, marble.maps.diffuse) > 10.0
    flat_grey = np.full((64, 64, 3), 0.5, np.float32)
    assert palette_delta_e(bricks.palette, flat_grey) > palette_delta_e(bricks.palette, bricks.maps.diffuse)


def test_edge_f1_tolerates_two_pixels_and_no_more():
    sketch = generate(5, 128, family="bricks").sketch
    assert edge_f1(sketch, sketch) == 1.0
    assert edge_f1(sketch, np.roll(sketch, 2, axis=1)) > 0.95
    assert edge_f1(sketch, np.roll(sketch, 6, axis=0)) < 0.7
    assert edge_f1(sketch, np.zeros_like(sketch)) == 0.0


def test_family_classifier_recognises_held_out_families_sharp_and_blurred():
    classifier = FamilyClassifier(train_per_family=6, size=96)
    held = [generate(7_000_000 + k, 96, family=family) for k, family in enumerate(FAMILY_NAMES)]
    for sigma in (0, 2):  # an autoencoder's output is a blurred input, at best
        accuracy = np.mean([classifier.predict(blur_maps(h.maps, sigma)) == FAMILY_NAMES.index(h.family) for h in held])
        assert accuracy >= 0.7, sigma  # chance is 1/11


def test_generation_figures_come_out_of_a_tiny_model():
    """The whole generation evaluation, on a random tiny model: every figure a finite number in range
    (the palettes it requests are numpy values, as the held-out materials give them)."""
    from matfuse_lab.evaluate import evaluate_generation
    from matfuse_usd.model.pipeline import MatFusePipeline
    pipe = MatFusePipeline.from_pretrained("tiny", device="cpu")
    report = evaluate_generation(pipe, count=2, steps=1, size=64, per_family=1, sampler="dpmpp-2m")
    assert report["sampler"] == "dpmpp-2m" and report["samples"] == 2
    for key in ("palette_delta_e", "palette_delta_e_unconditional", "sketch_edge_f1", "text_family_accuracy"):
        assert np.isfinite(report[key]) and report[key] >= 0, key
    assert 0 <= report["text_family_accuracy"] <= 1 and 0 <= report["sketch_edge_f1"] <= 1


def test_eval_real_on_the_shared_real_materials(tiny_model, tmp_path):
    """`eval --real FOLDER --real-only` on the three real materials, tiny model: the figures' shape
    (a random model's values mean nothing), through the CLI a user runs."""
    import json
    import subprocess
    import sys

    from .conftest import FIXTURES, REPO
    out = subprocess.run([sys.executable, "-m", "matfuse_lab", "eval", "--model", tiny_model, "--real",
                          FIXTURES / "real-materials", "--real-only", "--steps", "1", "--sampler", "dpmpp-2m",
                          "--out", tmp_path / "eval.json"], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads((tmp_path / "eval.json").read_text())
    real = report["real"]
    assert "vq" not in report and real["materials"] == ["asphalt_floor", "castle_brick", "old_wood_floor"]
    for name in ("diffuse", "normal", "roughness", "specular"):
        figures = real["vq"][name]
        assert all(np.isfinite(figures[k]) and figures[k] >= 0 for k in ("vq", "mean_colour", "blur_1px", "blur_2px"))
    for name in ("diffuse", "normal"):  # real maps have detail a blur loses (their specular may be constant)
        assert 0 < real["vq"][name]["blur_1px"] < real["vq"][name]["blur_2px"]
    assert 0 <= real["generation"]["sketch_edge_f1_ground_truth"] <= 1
    assert np.isfinite(real["generation"]["palette_delta_e"])
    for figures in real["photo"]["materials"].values():  # photo materials beside their baselines
        assert figures["diffuse_kept_exactly"] and figures["normal_angular_error_flat"] > 0
        assert all(np.isfinite(v) for k, v in figures.items() if k != "diffuse_kept_exactly")
    assert set(real["image_prompt"]) >= {"palette_delta_e_full", "palette_delta_e_embedding", "sketch_edge_f1_full"}
    refused = subprocess.run([sys.executable, "-m", "matfuse_lab", "eval", "--real-only"],
                             capture_output=True, text=True, cwd=REPO)
    assert refused.returncode == 2 and "--real-only needs --real" in refused.stderr
