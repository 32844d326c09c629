"""The UNet's texel-density condition: trained on procedural crops seen closer, told the detail
pass's density, silent until trained, the same on ONNX Runtime."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from matfuse_lab.data.datasets import ProceduralCropsDataset
from matfuse_lab.data.procedural import procedural_maps
from matfuse_usd.model.backends import OnnxUNet
from matfuse_usd.model.checkpoint import from_pretrained
from matfuse_usd.model.config import tiny
from matfuse_usd.model.highres import add_detail
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.sampling import Conditioning
from matfuse_lab.train.common import load_state

from .conftest import REPO
from .test_train import COMMON

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def density_model(seed: int = 0) -> MatFuseModel:
    config = tiny()
    config = dataclasses.replace(config, unet=dataclasses.replace(config.unet, density_condition=True))
    torch.manual_seed(seed)
    return MatFuseModel(config).eval()


def inputs(batch=2, side=8):
    torch.manual_seed(1)
    return (torch.randn(batch, 12, side, side), torch.tensor([900, 100][:batch]), torch.randn(batch, 4, side, side),
            torch.randn(batch, 3, 64))


def test_a_new_density_condition_is_silent_until_trained():
    """Zero-initialised: a UNet given the condition computes what it did without it, at any density;
    once its embedding has weights, densities differ."""
    model = density_model()
    plain = MatFuseModel(tiny()).eval()
    plain.load_state_dict({k: v for k, v in model.state_dict().items() if "class_embedding" not in k})
    x = inputs()
    with torch.no_grad():
        torch.testing.assert_close(model.denoise(*x, density=8.0), plain.denoise(*x))
        torch.nn.init.normal_(model.unet.class_embedding.linear_2.weight)
        assert not torch.allclose(model.denoise(*x, density=8.0), model.denoise(*x, density=1.0), atol=1e-3)
        torch.testing.assert_close(model.denoise(*x, density=1.0), model.denoise(*x))


def test_onnx_takes_the_density_as_an_input(tmp_path):
    model = density_model()
    torch.nn.init.normal_(model.unet.class_embedding.linear_2.weight)
    onnx, x = OnnxUNet(model, cache=tmp_path), inputs()
    with torch.no_grad():
        for density in (1.0, 4.0):  # one graph: the density is fed, not baked in
            torch.testing.assert_close(onnx(*x, density=density), model.denoise(*x, density=density),
                                       atol=1e-4, rtol=1e-4)
    assert len(onnx.sessions) == 1


def test_the_detail_pass_draws_at_the_final_density():
    model = density_model()
    seen = []

    def unet(latent, t, sketch_feat, context, density=1.0):
        seen.append(density)
        return model.denoise(latent, t, sketch_feat, context, density)
    cond = Conditioning(torch.zeros(1, 3, 64), torch.zeros(1, 4, 4, 4))
    coarse = torch.rand(1, 12, 32, 32) * 2 - 1
    out = add_detail(model, unet, coarse, 128, cond, cond, 1.0, "ddim", 4, torch.randn(1, 12, 16, 16), True,
                     tile=None)
    assert out.shape == (1, 12, 128, 128) and set(seen) == {4.0}


def test_crops_are_windows_of_the_material_rendered_larger():
    data = ProceduralCropsDataset(range(3), densities=(2, 4), crops=2, size=32, flip=False)
    assert len(data) == 6 and [data.density(i) for i in range(6)] == [2, 2, 4, 4, 2, 2]
    item = data.load(2)
    assert item["density"] == 4.0 and item["maps"].shape == (12, 32, 32)
    large, *_ = procedural_maps(1, 128)
    packed = large.to_packed()  # (12, 128, 128)
    hits = [(y, x) for y in range(97) for x in range(97)
            if np.allclose(packed[:, y:y + 32, x:x + 32], item["maps"].numpy())]
    assert hits, "the crop is a window of the seed's material at 4x the size"


def test_ldm_trains_with_density_crops_and_resumes(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    train = [sys.executable, "-m", "matfuse_lab", "train"]
    vq_run, ldm_run, model_dir = tmp_path / "vq", tmp_path / "ldm", tmp_path / "model"
    subprocess.run([*train, "vq", "--out", str(vq_run), "--steps", "1", "--crop", "32", *COMMON],
                   check=True, capture_output=True, env=env)
    ldm = [*train, "ldm", "--vq", str(vq_run), "--out", str(ldm_run), *COMMON,
           "--densities", "2,4", "--density-seeds", "0:2", "--density-crops", "2"]
    out = subprocess.run([*ldm, "--steps", "2"], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    cache = load_state(ldm_run / "latents.pt")
    assert cache["density"].tolist() == [1.0] * 8 + [2.0, 2.0, 4.0, 4.0]
    assert len(cache["latents"]) == len(cache["text"]) == len(cache["sketches"]) == 12
    out = subprocess.run([*ldm, "--steps", "3", "--model-out", str(model_dir)], capture_output=True, text=True,
                         env=env)
    assert out.returncode == 0 and "encoding" not in out.stdout, out.stderr[-2000:]
    assert from_pretrained(model_dir).config.unet.density_condition
    other = subprocess.run([*ldm, "--steps", "4", "--densities", "8"], capture_output=True, text=True, env=env)
    assert other.returncode == 2 and "give the run a new --out" in other.stderr, other.stderr[-2000:]


def test_feature_caching_keeps_the_density_in_both_branches():
    from matfuse_usd.model.feature_cache import CachedUNet
    model = density_model()
    torch.nn.init.normal_(model.unet.class_embedding.linear_2.weight, std=0.1)
    x = inputs()
    cached = CachedUNet(model, interval=2)
    with torch.no_grad():
        whole = model.denoise(*x, density=4.0)
        full, shallow = cached(*x, density=4.0), cached(*x, density=4.0)
        torch.testing.assert_close(full, whole)
        assert (shallow - whole).abs().max() < 1e-5
