"""Real scans as training data for the VQ and the UNet: the specular workflow, captions, the mix with
procedural materials, held-out folds, and the GPU fine-tune script run on a CPU with a tiny model."""

import os
import subprocess
import time

import numpy as np
import pytest
import torch

from matfuse_lab.data.datasets import DatasetError, MixedDataset, ProceduralDataset, RealPBRDataset
from matfuse_lab.data.real_pbr import family_folds, load_real_pbr, real_caption, specular_workflow, tint_metal
from matfuse_lab.train.config import VQTrainConfig
from matfuse_lab.train.data import build_dataset
from matfuse_usd.maps import linear_to_srgb, srgb_to_linear

from .conftest import FIXTURES, REPO, real_subset

REAL_PBR = FIXTURES / "real-pbr"


@pytest.fixture(scope="module")
def scans():
    return load_real_pbr(REAL_PBR)


def test_the_specular_workflow_mixes_albedo_and_f0_by_metalness_in_linear_light():
    albedo = np.array([[[0.9, 0.6, 0.2], [0.9, 0.6, 0.2], [0.9, 0.6, 0.2]]], np.float32)  # (1, 3, 3)
    metal = np.array([[[0.0], [1.0], [0.5]]], np.float32)
    normal = np.tile(np.array([0, 0, 1], np.float32), (1, 3, 1))
    maps = specular_workflow(albedo, normal, np.full((1, 3, 1), 0.4, np.float32), metal)
    np.testing.assert_allclose(maps.diffuse[0, 0], albedo[0, 0], atol=1e-5)  # a dielectric keeps its colour
    np.testing.assert_allclose(maps.specular[0, 0], linear_to_srgb(np.float32(0.04)), atol=1e-5)
    np.testing.assert_allclose(maps.diffuse[0, 1], 0, atol=1e-6)  # a bare metal has no diffuse ...
    np.testing.assert_allclose(maps.specular[0, 1], albedo[0, 1], atol=1e-5)  # ... and its colour as F0
    half = srgb_to_linear(albedo[0, 2])  # mixed in linear light, not in sRGB
    np.testing.assert_allclose(srgb_to_linear(maps.specular[0, 2]), 0.5 * 0.04 + 0.5 * half, atol=1e-5)
    np.testing.assert_allclose(maps.normal[0, 0], [0.5, 0.5, 1.0])


def test_captions_name_the_scan_its_colour_and_family_and_the_measured_material(scans):
    caption = {s.name.split("__")[-1]: real_caption(s) for s in scans}
    assert caption["Bricks059_red_brick"] == "red brick"  # the name's colour word, no other
    assert caption["Metal009_brushed_steel"] == "brushed steel grey metal, stainless steel"  # the database's name
    assert caption["WoodFloor051_oak_planks"].endswith(" wood") and "oak planks" in caption["WoodFloor051_oak_planks"]
    assert caption["grass002"] == "grass green ground"  # a colour word from the scan where its name has none
    assert all(not any(ch.isdigit() for ch in c) for c in caption.values())


def test_real_items_are_turned_crops_in_range_at_the_training_size(scans):
    data = RealPBRDataset(scans[:3], length=6, size=64, seed=1)
    item = data[4]
    assert item["maps"].shape == (12, 64, 64) and item["image"].shape == (3, 64, 64)
    assert item["sketch"].shape == (1, 64, 64) and item["palette"].shape == (5, 3)
    assert item["maps"].min() >= -1 and item["maps"].max() <= 1
    assert item["caption"] == real_caption(scans[4 % 3])
    normals = item["maps"][3:6] * 1.0
    assert torch.allclose(normals.norm(dim=0), torch.ones(64, 64), atol=0.02)  # unit vectors, encoded
    assert torch.equal(data.load(4)["maps"], data.load(4)["maps"])  # epoch 0's crop, what an LDM run encodes
    data.set_epoch(1)
    assert not torch.equal(data[4]["maps"], data.load(4)["maps"])  # each epoch draws its crops anew
    maps_only = RealPBRDataset(scans[:3], length=6, size=64, seed=1, conditions=False, crop=32)
    assert set(maps_only[0]) == {"maps", "caption"} and maps_only[0]["maps"].shape == (12, 32, 32)


def test_a_mix_holds_the_share_asked_and_every_item_of_the_first_part():
    first, second = ProceduralDataset(range(6), size=32), ProceduralDataset(range(100, 103), size=32)
    mixed = MixedDataset(first, second, 1 / 3)
    assert len(mixed) == 9
    captions = [mixed.load(i)["caption"] for i in range(len(mixed))]
    assert sorted(captions) == sorted([first.load(i)["caption"] for i in range(6)]
                                      + [second.load(i)["caption"] for i in range(3)])
    with pytest.raises(DatasetError, match="between 0 and 1"):
        MixedDataset(first, second, 1.0)


def test_a_held_out_fold_of_families_is_never_trained_on(scans, tmp_path):
    cfg = VQTrainConfig(out=str(tmp_path), train_seeds="0:4", size=32, real=str(REAL_PBR), hold_out="2/4",
                        real_share=0.5)
    data = build_dataset(cfg, crop=None)
    held_out = set(family_folds(scans, 4)[2])
    trained = {m.name for m in data.second.materials}
    assert trained and not trained & held_out and len(trained) + len(held_out) == len(scans)
    assert len(data) >= 2 * len(trained)  # each trained scan at least once an epoch
    with pytest.raises(ValueError, match="K/N"):
        VQTrainConfig(out=str(tmp_path), real=str(REAL_PBR), hold_out="4/4")
    with pytest.raises(ValueError, match="real folder"):
        VQTrainConfig(out=str(tmp_path), hold_out="1/4")
    with pytest.raises(ValueError, match="no manifest.json"):
        build_dataset(VQTrainConfig(out=str(tmp_path), train_seeds="0:2", real=str(tmp_path)), crop=None)


@pytest.mark.end_to_end
def test_the_gpu_script_fine_tunes_both_parts_within_its_minutes_and_delivers_small_files(tmp_path):
    """examples/train_real_on_gpu.sh on a CPU with a tiny model: both stages train on real and
    procedural items, the clock holds, and the delivered parts join into a model that loads."""
    from safetensors.torch import load_file

    from matfuse_usd.model.checkpoint import from_pretrained, save_pretrained
    from matfuse_usd.model.pipeline import MatFusePipeline
    init = tmp_path / "init"
    save_pretrained(MatFusePipeline.from_pretrained("tiny", device="cpu").model, init)
    env = {**os.environ, "DEVICE": "cpu", "INIT": str(init), "CONFIG": "tiny", "SEEDS": "0:6", "SIZE": "64",
           "VQ_BATCH": "2", "VQ_CROP": "32", "LDM_BATCH": "2", "VQ_SHARE": "0.5", "HOLD_OUT": "1/2", "RESERVE": "0.25",
           "PYTHONPATH": str(REPO), "PATH": f"{os.path.dirname(os.sys.executable)}:{os.environ['PATH']}"}
    minutes, out, real = 1.0, tmp_path / "out", real_subset(tmp_path / "real")  # brick and fabric: 6 scans
    start = time.monotonic()
    done = subprocess.run(["bash", str(REPO / "examples" / "train_real_on_gpu.sh"), str(out), str(minutes), str(real)], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    took = time.monotonic() - start
    assert done.returncode == 0, done.stderr[-3000:]
    assert took < minutes * 60 + 45, took  # the budget, plus one step and the export past the clock
    delivered = sorted(p.name for p in (out / "deliver").iterdir())
    assert len(delivered) <= 8 and all((out / "deliver" / p).stat().st_size <= 16 * 2**20 for p in delivered)
    for log in ("vq_losses.csv", "ldm_losses.csv"):
        assert len((out / "deliver" / log).read_text().splitlines()) >= 2, log  # a header and a step at least
    joined = tmp_path / "joined"
    joined.mkdir()
    for name in ("config.json", "empty_prompt.safetensors"):
        (joined / name).write_bytes((out / "deliver" / name).read_bytes())
    (joined / "model.safetensors").write_bytes(b"".join(
        (out / "deliver" / p).read_bytes() for p in delivered if p.startswith("model.safetensors.part-")))
    model = from_pretrained(joined)
    before, after = load_file(str(init / "model.safetensors")), load_file(str(joined / "model.safetensors"))
    assert not torch.equal(before["vq.decoder.conv_out.weight"].float(), after["vq.decoder.conv_out.weight"].float())
    assert model.config.name == "matfuse-tiny"


def test_a_tinted_metal_keeps_its_brightness_and_detail_and_the_dielectric_parts_their_colour(scans):
    rusty = next(s for s in scans if s.name.endswith("rustymetal"))
    rng = np.random.default_rng(3)
    tinted = tint_metal(rusty.color, rusty.metalness, rng)
    bare, rust = rusty.metalness[..., 0] > 0.99, rusty.metalness[..., 0] < 0.01
    assert bare.any() and rust.any()
    np.testing.assert_allclose(tinted[rust], rusty.color[rust], atol=0.01)  # metalness 8-bit: 0 to 2/255
    before, after = srgb_to_linear(rusty.color[bare]), srgb_to_linear(tinted[bare])
    gains = after.mean(axis=0) / before.mean(axis=0)
    assert gains.max() - gains.min() > 0.1  # another hue ...
    assert abs(after.mean() / before.mean() - 1) < 0.1  # ... at about the same brightness
    assert np.corrcoef(after[:, 1], before[:, 1])[0, 1] > 0.99  # the same scratches and grain
    # In the dataset: only when asked (metal_tints 0 draws the crops of runs made before it), and the
    # specular of a metal changes while a dielectric scan's maps stay as they were.
    steel = next(i for i, s in enumerate(scans) if s.name.endswith("brushed_steel"))
    brick = next(i for i, s in enumerate(scans) if s.name.endswith("red_brick"))
    pair = [scans[steel], scans[brick]]
    plain, tints = (RealPBRDataset(pair, size=64, seed=1, conditions=False, metal_tints=p) for p in (0.0, 1.0))
    assert torch.equal(plain[0]["maps"], RealPBRDataset(pair, size=64, seed=1, conditions=False)[0]["maps"])
    assert (tints[0]["maps"][9:] - plain[0]["maps"][9:]).abs().mean() > 0.02
    torch.testing.assert_close(tints[1]["maps"], plain[1]["maps"], atol=1e-4, rtol=0)  # sRGB round trip only


def test_the_lab_reads_default_as_the_shipped_model_as_the_docs_benchmark_commands_name_it():
    from matfuse_lab.train.common import read_config, read_vq
    from matfuse_usd.model.checkpoint import DEFAULT_MODEL
    from matfuse_usd.model.config import MatFuseConfig
    assert read_config("default") == MatFuseConfig.load(DEFAULT_MODEL / "config.json")
    config, weights = read_vq("default")
    assert config == read_config("default").vq and "decoder.conv_out.weight" in weights
