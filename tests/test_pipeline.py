"""The public generation API on a randomly initialised `tiny` model (CPU)."""

import numpy as np
import pytest
import torch

from matfuse_usd.maps import MAP_NAMES, MaterialMaps
from matfuse_usd.priors.lexicon import FINISHES
from matfuse_usd.model.estimator import EstimatorConfig, MapEstimator, estimate
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.photo import DIELECTRIC_SPECULAR, fit_photo, photo_diffuse
from matfuse_usd.model.blending import FEATHER_PX
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.model.tiling import seam_ratio
from matfuse_usd.request import MaterialRequest, RequestError, read_inputs
from matfuse_usd.textures import read_image, read_maps, write_image, write_maps

from .conftest import EXAMPLES, uneven_tiny_config

RES, STEPS = 64, 6


@pytest.fixture(scope="module")
def pipe():
    torch.manual_seed(0)
    return MatFusePipeline.from_pretrained("tiny", device="cpu")


def request(**kw):
    return MaterialRequest(**{"resolution": RES, "steps": STEPS, **kw})


def generate(pipe, requests):
    """Maps of a request or list naming files: their pictures read first, as a job does."""
    inputs = read_inputs(requests) if isinstance(requests, MaterialRequest) else [read_inputs(r) for r in requests]
    return pipe(requests, inputs, progress=False)


def test_every_condition_mix_generates(pipe):
    reqs = [request(), request(prompt="rusty metal"), request(palette=((0.8, 0.2, 0.1), (0.1, 0.1, 0.1))),
            request(sketch=str(EXAMPLES / "requests" / "sketch.png")),  # a 256 px sketch, resized to 64
            request(image=str(EXAMPLES / "requests" / "reference.png"), guidance_scale=1.0)]
    out = generate(pipe, reqs)
    assert len(out) == len(reqs)
    for maps in out:
        assert isinstance(maps, MaterialMaps) and maps.resolution == (RES, RES)
        assert maps.roughness.shape == (RES, RES, 1)
        n = maps.normal * 2 - 1
        np.testing.assert_allclose(np.linalg.norm(n, axis=2), 1.0, atol=1e-3)  # unit normals
    assert not np.array_equal(out[0].diffuse, out[1].diffuse)  # conditions change the result


def test_seed_reproduces_and_batching_matches(pipe):
    a = pipe(request(prompt="oak", seed=5), progress=False)
    b = pipe(request(prompt="oak", seed=5), progress=False)
    c = pipe(request(prompt="oak", seed=6), progress=False)
    assert all(np.array_equal(getattr(a, m), getattr(b, m)) for m in MAP_NAMES)
    assert not np.array_equal(a.diffuse, c.diffuse)
    batched = pipe([request(prompt="oak", seed=6), request(prompt="oak", seed=5)], progress=False)
    for m in MAP_NAMES:  # batching only changes float rounding
        np.testing.assert_allclose(getattr(batched[1], m), getattr(a, m), atol=1e-4)


def test_progress_bar_can_be_turned_off(pipe, capsys):
    pipe(request(), progress=False)
    assert capsys.readouterr().err == ""
    pipe(request(), progress=True)
    assert "DPM++ 2M" in capsys.readouterr().err  # the default sampler's bar


def test_tiling_seam_ratio(pipe):
    """Seam ratio per map (wrap-edge difference / interior neighbour difference), mean over seeds."""
    tiled = np.mean([[seam_ratio(a) for _, a in pipe(request(prompt="x", seed=s), progress=False).items()]
                     for s in range(3)], axis=0)
    plain = np.mean([[seam_ratio(a) for _, a in pipe(request(prompt="x", seed=s, tileable=False),
                                                         progress=False).items()] for s in range(3)], axis=0)
    print("seam ratio tileable", np.round(tiled, 3), "not tileable", np.round(plain, 3))
    assert (tiled <= 1.2).all(), tiled
    assert plain.max() > 1.2  # the measure does see a seam when tiling is off


@pytest.fixture
def edit_setup(tmp_path):
    rng = np.random.default_rng(0)
    y = np.linspace(0, 1, RES, dtype=np.float32)
    source = MaterialMaps(diffuse=np.stack([np.tile(y[:, None], (1, RES))] * 3, axis=2),
                          normal=np.full((RES, RES, 3), 0.5) + [0, 0, 0.5],
                          roughness=rng.uniform(0.4, 0.6, (RES, RES, 1)), specular=np.full((RES, RES, 3), 0.2))
    files = {k: str(v) for k, v in write_maps(source, tmp_path, "src").items()}
    mask = np.zeros((RES, RES), dtype=np.float32)
    mask[RES // 2:] = 1.0  # regenerate the lower half
    write_image(tmp_path / "mask.png", mask)
    return read_maps(files), files, str(tmp_path / "mask.png")


def test_edit_keeps_other_maps_pixel_identical(pipe, edit_setup):
    source, files, _ = edit_setup
    out = generate(pipe, request(prompt="moss", edit_maps=("diffuse", "roughness"), edit_source_maps=files))
    for name in ("normal", "specular"):
        assert np.array_equal(getattr(out, name), getattr(source, name)), name
    assert not np.array_equal(out.diffuse, source.diffuse)


def test_masked_edit_keeps_region_and_blends_without_seam(pipe, edit_setup):
    source, files, mask = edit_setup
    out = generate(pipe, request(prompt="moss", edit_maps=("diffuse",), edit_mask=mask, edit_source_maps=files))
    half = RES // 2
    assert np.array_equal(out.diffuse[:half], source.diffuse[:half])  # kept region, exactly
    assert np.array_equal(out.normal, source.normal)
    assert np.abs(out.diffuse[half + FEATHER_PX:] - source.diffuse[half + FEATHER_PX:]).mean() > 0.01
    # No seam: the step across the mask border is no larger than the steps inside the new region.
    border = np.abs(out.diffuse[half] - out.diffuse[half - 1]).mean()
    inside = np.abs(np.diff(out.diffuse[half + FEATHER_PX:], axis=0)).mean()
    print("edit border step", border, "interior step", inside)
    assert border <= inside


def test_per_map_latent_widths_generate_and_edit(edit_setup):
    """A model whose maps have latents of different widths samples and edits one map (the edit's
    keep mask is built from each map's own latent channels)."""
    torch.manual_seed(0)
    uneven = MatFusePipeline(MatFuseModel(uneven_tiny_config()), device="cpu")
    source, files, mask = edit_setup
    assert uneven(request(prompt="moss"), progress=False).resolution == (RES, RES)
    out = generate(uneven, request(prompt="moss", edit_maps=("roughness",), edit_mask=mask, edit_source_maps=files))
    for name in ("diffuse", "normal", "specular"):
        assert np.array_equal(getattr(out, name), getattr(source, name)), name
    assert np.array_equal(out.roughness[:RES // 2], source.roughness[:RES // 2])
    assert not np.array_equal(out.roughness, source.roughness)


def test_bad_input_is_a_clear_error(pipe, tmp_path):
    with pytest.raises(RequestError, match="multiple of 8"):
        request(resolution=60)
    with pytest.raises(RequestError, match="at most 5"):
        request(palette=((0.1, 0.1, 0.1),) * 6)
    with pytest.raises(ValueError, match=r"\(12, H, W\)"):
        MaterialMaps.from_packed(np.zeros((3, 8, 8)))
    with pytest.raises(ValueError, match="dtype"):
        MatFusePipeline(pipe.model, dtype="int4")


def test_bf16_holds_the_unet_and_decoder_in_bf16_and_makes_the_maps_of_autocast(pipe):
    import contextlib
    import copy

    from matfuse_usd.model.devices import cpu_has_bf16
    model = copy.deepcopy(pipe.model)
    slow = cpu_has_bf16() is False  # emulated bf16: allowed from the API, with a warning
    with pytest.warns(RuntimeWarning, match="without bf16") if slow else contextlib.nullcontext():
        fast = MatFusePipeline(model, device="cpu", dtype="bf16")
    assert model.unet.conv_in.weight.dtype == torch.bfloat16 and model.unet.conv_norm_out.weight.dtype == torch.float32
    decoder = model.vq.decoder
    assert decoder.conv_in.weight.dtype == torch.bfloat16 and decoder.conv_norm_out.weight.dtype == torch.float32
    assert model.vq.post_quant_conv.weight.dtype == torch.bfloat16
    latent = torch.randn(1, model.config.vq.latent_channels, 4, 4, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        decoded = model.from_latent(latent)  # under autocast, whatever the caller's context: float32 maps
        exact = pipe.model.from_latent(latent)  # the fp32 decoder's: near (a random decoder's, 2-3 %)
    assert decoded.dtype == torch.float32
    error = (decoded - exact).abs()
    assert error.mean() < 0.05 * exact.abs().mean() and error.max() < 0.05 * exact.abs().max()
    maps = fast(request(prompt="slate"), progress=False)
    assert maps.resolution == (RES, RES) and np.isfinite(maps.diffuse).all()
    model.unet.float()  # fp32 weights cast by autocast on every call, as bf16 ran before: the same maps
    again = fast(request(prompt="slate"), progress=False)
    assert all(np.array_equal(getattr(again, name), a) for name, a in maps.items())


def test_int8_holds_the_transformer_linears_in_int8_and_generates_near_fp32(pipe):
    import copy

    from matfuse_usd.model.int8 import Int8Linear
    from matfuse_usd.model.layers import BasicTransformerBlock
    model = copy.deepcopy(pipe.model)
    int8 = MatFusePipeline(model, device="cpu", dtype="int8")
    blocks = [b for b in model.unet.modules() if isinstance(b, BasicTransformerBlock)]
    assert blocks and all(not isinstance(m, torch.nn.Linear) for b in blocks for m in b.modules())
    assert sum(isinstance(m, Int8Linear) for m in model.unet.modules()) == 10 * len(blocks)  # 2x q k v out, ff 2
    assert isinstance(model.unet.time_embedding.linear_1, torch.nn.Linear)  # the timestep stays fp32
    assert int8.backend == "eager" and int8.precision == "int8"
    fp32 = generate(pipe, request(prompt="slate", seed=4))
    maps = generate(int8, request(prompt="slate", seed=4))
    diff = np.abs(maps.diffuse - fp32.diffuse)
    assert 0 < diff.mean() < 0.02, diff.mean()
    with pytest.raises(ValueError, match="the onnx backend runs fp32 on the CPU only; use backend 'eager' for cpu / int8"):
        MatFusePipeline(copy.deepcopy(pipe.model), device="cpu", dtype="int8", backend="onnx")


def test_freed_memory_is_handed_back_before_each_decode_where_glibc_can(pipe, monkeypatch):
    import platform

    from matfuse_usd.model import matfuse, memory
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert memory._malloc_trim() is not None  # the lever is there on the platform it was measured on
    calls = []
    monkeypatch.setattr(matfuse, "release_freed_memory", lambda: calls.append(1) or memory.release_freed_memory())
    generate(pipe, request(prompt="slate", seed=4))
    assert calls == [1]  # one material, one decode


def test_an_int8_linear_quantizes_each_sample_over_its_own_range():
    from matfuse_usd.model.int8 import Int8Linear
    torch.manual_seed(0)
    linear = torch.nn.Linear(64, 96)
    x = torch.randn(3, 50, 64) * torch.tensor([1.0, 30.0, 0.01]).view(3, 1, 1)  # ranges far apart
    with torch.no_grad():
        ours, exact = Int8Linear(linear)(x), linear(x)
        for i in range(3):  # alone or beside a sample 3,000 times wider: the same numbers
            assert torch.equal(Int8Linear(linear)(x[i:i + 1]), ours[i:i + 1])
            error = (ours[i] - exact[i]).norm() / exact[i].norm()
            assert error < 0.03, (i, error)


def test_dtype_auto_is_bf16_where_a_probe_kept_for_the_machine_finds_it_fast(pipe, tmp_path, monkeypatch):
    import copy
    import json

    from matfuse_usd.model import devices
    from matfuse_usd.model.devices import resolve_dtype
    monkeypatch.setenv("MATFUSE_CACHE_DIR", str(tmp_path))
    probe = devices.probe_bf16()  # measured on this machine, whichever it is
    assert probe["fp32_ms"] > 0 and probe["bf16_ms"] > 0
    assert probe["bf16"] == (probe["fp32_ms"] >= devices.BF16_MIN_SPEEDUP * probe["bf16_ms"])
    has_bf16 = devices.cpu_has_bf16() is not False
    if not has_bf16:
        assert not probe["bf16"]  # emulated bf16 never wins
    cpu = "bf16" if has_bf16 and probe["bf16"] else "fp32"
    assert resolve_dtype("auto", "cpu") == resolve_dtype("auto", "cpu", "eager") == cpu
    assert resolve_dtype("auto", "cpu", "onnx") == "fp32"  # ONNX Runtime runs fp32 only
    assert resolve_dtype("auto", "cuda") == resolve_dtype("auto", "mps") == "fp32"
    assert resolve_dtype("fp32", "cpu") == "fp32" and resolve_dtype("bf16", "cpu", "eager") == "bf16"
    with pytest.raises(ValueError, match="dtype must be one of auto, fp32, bf16, fp16, int8, not 'int4'"):
        resolve_dtype("int4")
    auto = MatFusePipeline(copy.deepcopy(pipe.model), device="cpu", dtype="auto")
    assert auto.precision == cpu and (auto.backend == "eager" or cpu == "fp32")

    # From then on the kept record decides, not a new measurement.
    path = tmp_path / devices.PROBE_NAME
    kept = json.loads(path.read_text())
    (key,) = kept
    kept[key] = {"fp32_ms": 1.0, "bf16_ms": 1.0, "bf16": not probe["bf16"]}  # what no measurement gave
    path.write_text(json.dumps(kept))
    assert devices.probe_bf16() == kept[key]
    assert resolve_dtype("auto", "cpu") == ("bf16" if has_bf16 and kept[key]["bf16"] else "fp32")
    path.write_text("{not json")  # a damaged record is measured again, and kept whole
    again = devices.probe_bf16()
    assert again["fp32_ms"] != 1.0 and json.loads(path.read_text()) == {key: again}



def test_dtype_auto_is_int8_for_a_large_unet_where_bf16_is_not_fast(tiny_model, tmp_path, monkeypatch):
    from matfuse_usd.model import devices
    from matfuse_usd.model.int8 import Int8Linear, int8_available
    from matfuse_usd.model.devices import model_dtype
    monkeypatch.setenv("MATFUSE_CACHE_DIR", str(tmp_path))
    bf16 = devices.cpu_has_bf16() is not False and devices.probe_bf16()["bf16"]
    small = "bf16" if bf16 else "fp32"
    large = "bf16" if bf16 else "int8" if int8_available() else "fp32"
    # From the configs alone: the official UNet (395M parameters) is large, the shipped one (11M) is not.
    assert model_dtype("auto", "official", "cpu") == large
    assert model_dtype("auto", "default", "cpu") == small
    assert model_dtype("auto", "official", "cpu", "onnx") == model_dtype("auto", "official", "cuda") == "fp32"
    assert model_dtype("auto", tmp_path / "no-model", "cpu") == small  # size unknown: the load says why
    assert model_dtype("fp32", "official", "cpu") == "fp32"
    # A model folder above the bar loads with its transformer linears in int8, and runs them eagerly.
    monkeypatch.setattr(devices, "LARGE_UNET_PARAMETERS", 1000)
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", dtype="auto")
    assert pipe.precision == large and pipe.backend == "eager"
    assert any(isinstance(m, Int8Linear) for m in pipe.model.unet.modules()) == (large == "int8")

@pytest.fixture
def photo_file(tmp_path):
    """A photo that does not tile: a diagonal ramp with a bright square off centre, RGBA 16-bit."""
    y, x = np.mgrid[0:RES, 0:RES].astype(np.float32) / RES
    rgb = np.stack([x, y * 0.8, 0.3 + 0.4 * x * y], axis=2)
    rgb[8:20, 40:52] = (0.9, 0.85, 0.2)
    path = write_image(tmp_path / "photo.png", np.concatenate([rgb, np.ones((RES, RES, 1))], axis=2), fmt="png16")
    return str(path), rgb


def test_photo_material_keeps_the_photo_as_diffuse_and_generates_the_rest(pipe, photo_file):
    path, rgb = photo_file
    out = generate(pipe, request(photo=path, tileable=False))
    assert np.array_equal(out.diffuse, read_image(path)[..., :3])  # the photo itself, alpha dropped
    plain = pipe(request(tileable=False), progress=False)
    for name in ("normal", "roughness", "specular"):
        assert getattr(out, name).std() > 0 and not np.array_equal(getattr(out, name), getattr(plain, name)), name
    resampled = generate(pipe, request(photo=path, tileable=False, resolution=2 * RES))
    assert resampled.resolution == (2 * RES, 2 * RES)
    # Above the native size the maps are laid out there and detailed; the photo is kept at the final size.
    assert np.array_equal(resampled.diffuse, fit_photo(read_image(path)[..., :3], 2 * RES))


def test_a_tileable_photo_above_the_native_size_tiles_and_keeps_the_photo(pipe, photo_file):
    path, _ = photo_file
    size = 2 * RES
    out = generate(pipe, request(photo=path, resolution=size))
    assert np.array_equal(out.diffuse, photo_diffuse(read_image(path)[..., :3], size, tileable=True))
    for name in ("diffuse", "normal", "roughness", "specular"):
        assert seam_ratio(getattr(out, name)) < 1.2, name


def test_tileable_photo_is_made_seamless_with_its_own_pixels(pipe, photo_file):
    path, rgb = photo_file
    out = generate(pipe, request(photo=path))
    assert seam_ratio(rgb) > 3  # the photo itself does not tile ...
    assert seam_ratio(out.diffuse) < 1.2  # ... its material does
    # every pixel is the photo's own: the centre where it was, the bands along its edges from elsewhere in it
    stored = read_image(path)[..., :3]
    assert np.array_equal(out.diffuse, photo_diffuse(stored, RES, tileable=True))
    band = RES // 16 + RES // 32 + 1
    centre = np.s_[band:RES - band, band:RES - band]
    assert np.array_equal(out.diffuse[centre], stored[centre])
    for name in ("normal", "roughness", "specular"):
        assert seam_ratio(getattr(out, name)) < 1.2, name


def tiny_estimator(metalness_bias: float) -> "MapEstimator":
    """A tiny map estimator whose metalness is all one way (its head's bias): a dielectric or a metal."""
    torch.manual_seed(0)
    model = MapEstimator(EstimatorConfig(widths=(8, 16))).eval()
    with torch.no_grad():
        model.head.bias[3] = metalness_bias
    return model


def test_photo_maps_are_read_from_the_photo_where_an_estimator_is_given(photo_file):
    path, _ = photo_file
    pipe = MatFusePipeline.from_pretrained("tiny", device="cpu", estimator=tiny_estimator(-10.0))
    stored = read_image(path)[..., :3]
    out = generate(pipe, request(photo=path, tileable=False))
    want = estimate(pipe.estimator, stored, tileable=False)
    assert np.array_equal(out.diffuse, stored)  # a dielectric keeps the photo exactly, with a grey specular
    np.testing.assert_allclose(out.specular, DIELECTRIC_SPECULAR, atol=1e-6)
    np.testing.assert_allclose(out.roughness, want["roughness"], atol=1e-6)
    np.testing.assert_allclose(out.normal * 2 - 1, want["normal"], atol=2e-2)  # 8-bit-like quantisation aside
    # a finish word narrows the roughness to its range; the maps keep the photo's resolution or the one asked
    polished = generate(pipe, request(photo=path, tileable=False, prompt="polished stone", resolution=2 * RES))
    assert polished.resolution == (2 * RES, 2 * RES)
    low, high = FINISHES["polished"]
    assert low - 1e-6 <= polished.roughness.min() and polished.roughness.max() <= high + 1e-6
    tiled = generate(pipe, request(photo=path))  # the maps of the photo made seamless, estimated wrapping around
    seamless = photo_diffuse(stored, RES, tileable=True)
    assert np.array_equal(tiled.diffuse, seamless) and seam_ratio(tiled.diffuse) < 1.2
    np.testing.assert_allclose(tiled.roughness, estimate(pipe.estimator, seamless, tileable=True)["roughness"],
                               atol=1e-6)
    # bare metal reflects the photo's colour over a black diffuse
    pipe.estimator = tiny_estimator(10.0)
    metal = generate(pipe, request(photo=path, tileable=False))
    assert np.array_equal(metal.specular, stored) and not metal.diffuse.any()


def test_an_edit_decodes_each_source_map_once(pipe, edit_setup, monkeypatch):
    """An edit's source maps are decoded once, by read_inputs; sorting, grouping, batching and
    sampling it read no file (the model takes arrays, never paths)."""
    import matfuse_usd.textures as textures
    _, files, _ = edit_setup
    decoded = []
    real = textures.read_image
    monkeypatch.setattr(textures, "read_image", lambda path: decoded.append(str(path)) or real(path))
    edit = request(prompt="moss", edit_maps=("diffuse",), edit_source_maps=files)
    inputs = read_inputs(edit)
    assert sorted(decoded) == sorted(map(str, files.values())), decoded
    for name in ("read_image", "read_colour_image", "read_maps", "image_size"):
        monkeypatch.setattr(textures, name, lambda *a, **k: pytest.fail("the pipeline read a file"))
    pipe(edit, inputs, progress=False)


def test_a_request_naming_files_needs_its_pictures_and_latents_can_be_given(pipe, edit_setup):
    _, files, mask = edit_setup
    edit = request(prompt="moss", edit_maps=("diffuse",), edit_mask=mask, edit_source_maps=files)
    with pytest.raises(ValueError, match="read_inputs"):
        pipe(edit, progress=False)
    with pytest.raises(ValueError, match="source maps' size"):
        generate(pipe, request(prompt="moss", edit_maps=("diffuse",), edit_source_maps=files, resolution=2 * RES))
    # A caller's own noise, as diffusers pipelines take `latents`: the seed's noise gives the seed's maps.
    shape = (pipe.model.config.vq.latent_channels, RES // pipe.resolution_step, RES // pipe.resolution_step)
    seeded = torch.randn(shape, generator=torch.Generator().manual_seed(3))
    own = pipe(request(prompt="oak", seed=99), latents=seeded, progress=False)
    assert np.array_equal(own.diffuse, pipe(request(prompt="oak", seed=3), progress=False).diffuse)
    with pytest.raises(ValueError, match="latents must be"):
        pipe(request(), latents=seeded[:, :4], progress=False)


def test_a_batch_without_images_never_runs_the_image_tower(pipe, monkeypatch):
    pipe(request(prompt="oak"), progress=False)  # the null tokens of this size, made once
    calls = []
    real = pipe.model.prompts.encode_image
    monkeypatch.setattr(pipe.model.prompts, "encode_image", lambda images: calls.append(len(images)) or real(images))
    plain = pipe([request(prompt="oak"), request(palette=((0.5, 0.2, 0.1),))], progress=False)
    assert calls == []
    with_image = generate(pipe, [request(prompt="oak"), request(image=str(EXAMPLES / "requests" / "reference.png"))])
    assert calls == [2]
    # Batched beside an image, the image-less request is what it was without the tower run.
    np.testing.assert_allclose(with_image[0].diffuse, plain[0].diffuse, atol=1e-4)
