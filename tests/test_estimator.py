"""The photo -> maps estimator: its training crops (turned normals stay the surface's), a tiny
resumable training run on the real scans, and its files."""

import json

import numpy as np
import torch

from matfuse_lab.data.real_pbr import family_folds, load_real_pbr, sample_crop, turn
from matfuse_lab.train.estimator import main as train
from matfuse_usd.model.estimator import EstimatorConfig, MapEstimator

from .conftest import FIXTURES, real_subset

REAL_PBR = FIXTURES / "real-pbr"


def normal_of(height: np.ndarray) -> np.ndarray:
    """OpenGL (+Y up, rows going down) unit normals of a height field, (H, W, 3)."""
    gy, gx = np.gradient(height)
    n = np.stack([-gx, gy, np.ones_like(height)], axis=2)  # rows go down: up the image is -row
    return n / np.linalg.norm(n, axis=2, keepdims=True)


def test_turned_and_mirrored_normals_are_the_turned_surfaces_normals():
    y, x = np.mgrid[0:64, 0:64] / 64.0
    height = np.sin(2 * np.pi * x) * 0.3 + (y ** 2) * 0.7 + 0.2 * x * y  # no symmetry to hide a sign error
    maps = {"normal": normal_of(height), "height": height[..., None]}
    for quarter_turns in range(4):
        for flip in (False, True):
            turned = turn(maps, quarter_turns, flip)
            expected = normal_of(turned["height"][..., 0])
            inner = (slice(2, -2), slice(2, -2))  # np.gradient is one-sided at the border
            np.testing.assert_allclose(turned["normal"][inner], expected[inner], atol=1e-6)


def test_crops_hold_every_map_at_the_crop_size_with_unit_normals():
    materials = load_real_pbr(REAL_PBR)
    assert len(materials) == 74
    rng = np.random.default_rng(0)
    crop = sample_crop(materials[0], rng, 64)
    for name in ("color", "normal", "roughness", "metalness", "height"):
        assert crop[name].shape[:2] == (64, 64), name
    np.testing.assert_allclose(np.linalg.norm(crop["normal"], axis=2), 1.0, atol=1e-4)
    folds = family_folds(materials, 4)
    assert sorted(sum(folds, [])) == sorted(m.name for m in materials)
    family = {m.name: m.family for m in materials}
    assert all(len({family[n] for n in f} & {family[n] for n in g}) == 0  # whole families to a fold
               for i, f in enumerate(folds) for g in folds[i + 1:])


def test_a_tiny_run_trains_resumes_and_writes_a_model_that_loads(tmp_path):
    run = tmp_path / "run"
    args = ["--real", str(real_subset(tmp_path / "real")), "--out", str(run), "--widths", "8,16", "--batch", "2",
            "--crop", "32", "--save-every", "2", "--hold-out", "1/2"]
    assert train(args + ["--steps", "2"]) == 0
    first = torch.load(run / "state.pt", weights_only=True)
    assert first["step"] == 2
    assert train(args + ["--steps", "4"]) == 0  # resumes from step 2
    assert torch.load(run / "state.pt", weights_only=True)["step"] == 4
    report = json.loads((run / "held_out.json").read_text())["summary"]
    assert report["materials"] == 3 and set(report["per_family"]) in ({"brick"}, {"fabric"})
    model = MapEstimator.load(run / "model")
    assert model.config == EstimatorConfig(widths=(8, 16))
    out = model(torch.rand(1, 3, 32, 32))
    assert out["normal"].shape == (1, 3, 32, 32) and out["roughness"].shape == (1, 1, 32, 32)
    torch.testing.assert_close(out["normal"].norm(dim=1), torch.ones(1, 32, 32))


def test_estimates_of_a_large_photo_in_tiles_match_one_whole_pass():
    from matfuse_usd.model.estimator import estimate
    torch.manual_seed(0)
    model = MapEstimator(EstimatorConfig(widths=(8, 16))).eval()
    rng = np.random.default_rng(0)
    photo = rng.random((96, 80, 3)).astype(np.float32)
    whole = estimate(model, photo, tileable=True, tile=512)
    tiled = estimate(model, photo, tileable=True, tile=48, overlap=16)
    assert whole["normal"].shape == (96, 80, 3) and tiled["roughness"].shape == (96, 80, 1)
    np.testing.assert_allclose(np.linalg.norm(tiled["normal"], axis=2), 1.0, atol=1e-5)
    # a pixel's estimate is its neighbourhood's, whichever tile it fell in (BatchNorm at inference)
    for name in ("normal", "roughness", "metalness"):
        np.testing.assert_allclose(tiled[name], whole[name], atol=1e-3, err_msg=name)


def test_the_estimates_of_a_tileable_photo_wrap_around():
    """Rolling a tileable photo rolls its maps: no seam at its edges, wherever they fall."""
    from matfuse_usd.model.estimator import estimate
    torch.manual_seed(0)
    model = MapEstimator(EstimatorConfig(widths=(8, 16))).eval()
    photo = np.random.default_rng(1).random((64, 64, 3)).astype(np.float32)
    maps = estimate(model, photo, tileable=True)
    rolled = estimate(model, np.roll(photo, (21, 37), axis=(0, 1)), tileable=True)
    for name in ("normal", "roughness", "metalness"):
        np.testing.assert_allclose(rolled[name], np.roll(maps[name], (21, 37), axis=(0, 1)), atol=1e-3)


def test_a_folder_with_only_some_maps_is_completed_by_the_estimator(tmp_path, monkeypatch):
    """import-maps' completion: the maps a folder has are kept exactly, the missing ones are the
    estimator's reading of its colour map, at its size (square or not)."""
    from matfuse_usd.generate import complete_maps
    from matfuse_usd.model import estimator as estimator_module
    from matfuse_usd.model.estimator import estimate
    from matfuse_usd.textures import read_image, write_image
    torch.manual_seed(0)
    model = MapEstimator(EstimatorConfig(widths=(8, 16))).eval()
    with torch.no_grad():
        model.head.bias[3] = -10.0  # a dielectric
    monkeypatch.setattr(estimator_module, "SHIPPED", model.save(tmp_path / "estimator"))
    rng = np.random.default_rng(2)
    files = {"diffuse": write_image(tmp_path / "diffuse.png", rng.random((40, 56, 3), np.float32)),
             "normal": write_image(tmp_path / "normal.png", rng.random((40, 56, 3), np.float32))}
    maps, provenance = complete_maps(files, ["roughness", "specular"], tileable=True)
    assert provenance["estimator"] == "shipped" and maps.resolution == (40, 56)
    for name, path in files.items():
        assert np.array_equal(getattr(maps, name), read_image(path)), name
    want = estimate(model, read_image(files["diffuse"]), tileable=True)
    np.testing.assert_allclose(maps.roughness, want["roughness"], atol=1e-6)
    np.testing.assert_allclose(maps.specular, 0.239, atol=1e-6)  # a dielectric's grey
