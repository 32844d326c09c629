"""Two-pass generation above the native tile: structure at the native density, detail over windows."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from pxr import Usd, UsdShade

from matfuse_usd.cache import cache_key

from matfuse_usd.model.config import tiny
from matfuse_usd.model.highres import resize_maps, structure_size
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.model.sampling import SCHEDULES, sample
from matfuse_usd.model.tiling import seam_ratio
from matfuse_usd.request import MaterialRequest, read_inputs
from matfuse_usd.textures import read_image

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_structure_size_is_the_extent_at_the_native_density():
    assert structure_size(2048, 1.0, 256, 8) == 256  # extent 1: the preview's material, 8x the texels
    assert structure_size(2048, 8.0, 256, 8) == 2048  # extent 8: eight tiles' worth, one pass
    assert structure_size(1024, 1.5, 256, 8) == 384
    assert structure_size(64, 0.001, 256, 8) == 8


@pytest.mark.parametrize("size", [48, 64, 40])
def test_wrapped_resizing_tiles(size):
    """Resizing a tileable map with wrap equals resizing three copies side by side, centre copy."""
    torch.manual_seed(0)
    maps = torch.rand(1, 12, 16, 16) * 2 - 1
    one = resize_maps(maps, size, wrap=True)
    three = resize_maps(maps.repeat(1, 1, 3, 3), 3 * size, wrap=True)[..., size:2 * size, size:2 * size]
    torch.testing.assert_close(one, three, atol=1e-5, rtol=0)
    assert not torch.allclose(resize_maps(maps, size, wrap=False), one, atol=1e-3)


@pytest.mark.parametrize("sampler", list(SCHEDULES))
def test_sampling_from_part_way_with_a_perfect_denoiser_returns_its_target(sampler):
    """SDEdit start: the last steps of every sampler, from init noised to the first step kept,
    end on init when the denoiser knows it (a wrong noise level or step count would not)."""
    model = MatFuseModel(tiny()).eval()
    torch.manual_seed(1)
    target = torch.randn(1, 12, 8, 8)
    seen = []

    def oracle(x, t):  # the UNet output (noise, the tiny model's prediction) that gives x0 = target
        seen.append(int(t))
        a = model.alphas_cumprod[int(t)]
        return (x - a.sqrt() * target) / (1 - a).sqrt()
    assert model.config.schedule.prediction_type == "epsilon"
    noise = torch.randn(1, 12, 8, 8)
    schedule = SCHEDULES[sampler](model, 10, strength=0.4)
    out = sample(oracle, schedule.start(target, noise), schedule, progress=False)
    if sampler == "ddim":  # the paper's DDIM ends on alpha_0 < 1: the start's noise, scaled, is left
        a0 = model.alphas_cumprod[0]
        target = a0.sqrt() * target + (1 - a0).sqrt() * noise
    torch.testing.assert_close(out, target, atol=1e-4, rtol=0)
    assert len(seen) == 4 and max(seen) < 500  # the last 4 of 10 steps, from about t = 400


@pytest.fixture(scope="module")
def pipe(tiny_model):
    return MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager", vq_tile=64)


def test_a_larger_map_of_extent_one_is_the_native_material_with_more_texels(pipe):
    preview = pipe(MaterialRequest(prompt="slate", resolution=64, steps=4, seed=5), progress=False)
    final = pipe(MaterialRequest(prompt="slate", resolution=192, steps=4, seed=5), progress=False)
    assert final.resolution == (192, 192)
    down = final.diffuse.reshape(64, 3, 64, 3, 3).mean((1, 3))
    assert np.sqrt(((down - preview.diffuse) ** 2).mean()) < 0.03
    other = pipe(MaterialRequest(prompt="slate", resolution=64, steps=4, seed=6), progress=False)
    assert np.sqrt(((down - other.diffuse) ** 2).mean()) > 0.03  # the bound above can fail
    np.testing.assert_allclose(np.linalg.norm(final.normal * 2 - 1, axis=2), 1.0, atol=1e-3)
    for name, image in final.items():
        assert seam_ratio(image) < 1.1, name  # tileable (the default) still tiles


def test_detail_pass_unet_sees_windows_and_vq_sees_tiles(pipe, monkeypatch):
    """What runs at the final size works window by window and tile by tile: the UNet never sees
    more than the native latent, the VQ no more than a tile and its halo."""
    unet_sizes, conv_sizes = [], []
    unet = pipe._unet
    monkeypatch.setattr(pipe, "_unet", lambda x, *a: unet_sizes.append(x.shape[-1]) or unet(x, *a))
    hooks = [m.register_forward_pre_hook(lambda m, args: conv_sizes.append(args[0].shape[-1]))
             for m in pipe.model.vq.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        pipe(MaterialRequest(prompt="slate", resolution=256, steps=4, seed=5), progress=False)
    finally:
        for h in hooks:
            h.remove()
    native_latent = pipe.model.config.resolution // 8
    assert max(unet_sizes) == native_latent and unet_sizes.count(native_latent) > 4
    assert max(conv_sizes) < 256 and max(conv_sizes) <= 64 + 2 * 16


def test_up_to_twice_the_native_size_the_detail_pass_is_the_conditional_unet_on_the_whole_latent(pipe, monkeypatch):
    """At 2x the detail pass calls the UNet on the whole latent (not nine windows) with the prompt's
    half alone (no unconditional half), and the maps still tile."""
    calls = []
    unet = pipe._unet
    monkeypatch.setattr(pipe, "_unet", lambda x, *a: calls.append(tuple(x.shape[:1] + x.shape[-1:])) or unet(x, *a))
    request = MaterialRequest(prompt="slate", resolution=128, steps=4, seed=5)
    assert request.guidance_scale > 1
    final = pipe(request, progress=False)
    native = pipe.model.config.resolution // 8
    assert calls[:4] == [(2, native)] * 4  # the structure pass: guided, [uncond; cond]
    assert calls[4:] == [(1, 2 * native)]  # the detail pass: the last 30 % of 4 steps, one call
    for name, image in final.items():
        assert seam_ratio(image) < 1.2, name


def test_up_to_twice_the_native_size_the_detail_pass_starts_from_the_latent_and_never_encodes(tiny_model):
    """At 2x the structure pass's latent is upsampled for the detail pass: the VQ encoders (read from
    the file at a first encode) are never read. Above 2x the maps are encoded again."""
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")
    final = pipe(MaterialRequest(prompt="slate", resolution=128, steps=4, seed=5), progress=False)
    assert final.resolution == (128, 128) and pipe.model.vq._read_encoders is not None
    for name, image in final.items():  # the random tiny model's detail moves it (1.6-4.1 where it does not tile)
        assert seam_ratio(image) < 1.2, name
    pipe(MaterialRequest(prompt="slate", resolution=192, steps=4, seed=5), progress=False)
    assert pipe.model.vq._read_encoders is None


def test_extent_at_the_size_itself_is_one_pass(pipe, monkeypatch):
    calls = []
    monkeypatch.setattr("matfuse_usd.model.pipeline.add_detail", lambda *a, **k: calls.append(a))
    maps = pipe(MaterialRequest(prompt="slate", resolution=128, extent=2.0, steps=3, seed=5), progress=False)
    assert maps.resolution == (128, 128) and calls == []
    small = pipe(MaterialRequest(prompt="slate", resolution=32, steps=3, seed=5), progress=False)
    assert small.resolution == (32, 32) and calls == []  # below the native density: made at 64, averaged down


def test_cli_resolution_and_extent_win_and_are_recorded(tmp_path, tiny_model):
    scene = tmp_path / "scene.usda"
    scene.write_text('#usda 1.0\n\ndef Mesh "Box" (prepend apiSchemas = ["MatFuseRequestAPI"])\n{\n'
                     '    string matfuse:prompt = "slate"\n    float matfuse:extent = 4\n}\n')
    out = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "generate", scene, "--out", tmp_path / "out",
                          "--model", tiny_model, "--steps", "2", "--resolution", "96", "--extent", "1.5",
                          "--no-thumbnail", "--quiet"], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/Box")).ComputeBoundMaterial()
    data = material.GetPrim().GetCustomDataByKey("matfuse")
    assert data["resolution"] == 96 and data["extent"] == 1.5
    textures = list((tmp_path / "out" / "textures").glob("*.png"))
    assert len(textures) == 4 and all(read_image(t).shape[:2] == (96, 96) for t in textures)
    assert cache_key(MaterialRequest(extent=1.5), str(tiny_model)) != cache_key(MaterialRequest(), str(tiny_model))
    refused = subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "generate", scene, "--out", tmp_path / "o2",
                              "--extent", "0"], capture_output=True, text=True, cwd=REPO)
    assert refused.returncode == 2 and "--extent" in refused.stderr



def test_an_edit_above_the_native_size_keeps_its_maps_exactly(pipe, tmp_path):
    """Edits run at their source's size and density, whatever the extent: kept maps come back as read."""
    from matfuse_usd.maps import MaterialMaps
    from matfuse_usd.textures import read_maps, write_maps
    rng = np.random.default_rng(0)
    source = MaterialMaps(diffuse=rng.uniform(0, 1, (128, 128, 3)), normal=np.full((128, 128, 3), 0.5) + [0, 0, 0.5],
                          roughness=rng.uniform(0.4, 0.6, (128, 128, 1)), specular=np.full((128, 128, 3), 0.2))
    files = {k: str(v) for k, v in write_maps(source, tmp_path, "src").items()}
    source = read_maps(files)
    edit = MaterialRequest(prompt="moss", steps=3, extent=1.0, resolution=128, edit_maps=("diffuse",),
                           edit_source_maps=files)
    out = pipe(edit, read_inputs(edit), progress=False)
    assert out.resolution == (128, 128)
    for name in ("normal", "roughness", "specular"):
        assert np.array_equal(getattr(out, name), getattr(source, name)), name
