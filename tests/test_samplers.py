"""The samplers: DDIM exactly as before the sampler seam, few-step solvers near a long DDIM run,
edits independent of their batch, and the sampler choice carried from USD to provenance."""

import numpy as np
import pytest
import torch
from pxr import Usd, UsdGeom

from matfuse_usd.model.config import tiny
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.model.sampling import (SCHEDULES, Conditioning, Inpainting, guided_denoiser, sample,
                                        volumetric_inpainting)
from matfuse_usd.request import MaterialRequest, read_inputs
from matfuse_usd.textures import read_maps, write_image
from matfuse_usd.usd.reader import read_requests

from .test_official_parity import conditions, official  # noqa: F401  (the official fixture set)


@torch.no_grad()
def ddim_as_it_was(model, x, cond, uncond, steps, guidance, inpaint=None):
    """The guided, inpainting DDIM loop exactly as it stood before samplers became functions."""
    scheduler = model.scheduler()
    scheduler.set_timesteps(steps)
    guidance = torch.as_tensor(guidance, dtype=x.dtype).reshape(-1, 1, 1, 1)
    for i, t in enumerate(scheduler.timesteps):
        if inpaint is not None:
            a = scheduler.alphas_cumprod[int(t)].to(torch.float64)
            q = (a.sqrt() * inpaint.x0.double() + (1 - a).sqrt() * inpaint.noise(i).double()).to(x.dtype)
            x = q * inpaint.mask + (1 - inpaint.mask) * x
        tb = torch.full((x.shape[0],), int(t), dtype=torch.long)
        out_u, out_c = model.denoise(torch.cat([x, x]), torch.cat([tb, tb]),
                                     torch.cat([uncond.sketch_feat, cond.sketch_feat]),
                                     torch.cat([uncond.context, cond.context])).chunk(2)
        x = scheduler.step(out_u + guidance * (out_c - out_u), t, x, eta=0.0).prev_sample
    return x


@torch.no_grad()
def test_ddim_is_bit_identical_to_the_loop_it_replaced(official):  # noqa: F811
    model, ref, sampler = official
    cond, uncond = conditions(ref)
    steps, scale = sampler["ddim_steps"], sampler["unconditional_guidance_scale"]
    inpaint = Inpainting(ref["inpaint_x0"], ref["inpaint_mask"], lambda i: ref["inpaint_noise"][i])
    for paint in (None, inpaint):
        new = sample(guided_denoiser(model, cond, uncond, scale), ref["ddim_xT"], SCHEDULES["ddim"](model, steps),
                     inpaint=volumetric_inpainting(model, paint) if paint else None, progress=False)
        assert torch.equal(new, ddim_as_it_was(model, ref["ddim_xT"], cond, uncond, steps, scale, paint))


@pytest.fixture(scope="module")
def tiny_setup():
    torch.manual_seed(0)
    model = MatFuseModel(tiny()).eval()
    c = model.config.vq.latent_channels
    x = torch.randn(2, c, 8, 8, generator=torch.Generator().manual_seed(1))
    context = torch.randn(2, 3, model.config.unet.context_dim, generator=torch.Generator().manual_seed(2))
    sketch = torch.randn(2, model.config.conditions.sketch_channels, 8, 8, generator=torch.Generator().manual_seed(3))
    cond, uncond = Conditioning(context, sketch), Conditioning(torch.zeros_like(context), torch.zeros_like(sketch))
    return model, x, guided_denoiser(model, cond, uncond, torch.tensor([5.0, 2.0]))


def relative_rmse(a, b):
    return ((a - b).pow(2).mean().sqrt() / b.pow(2).mean().sqrt()).item()


@torch.no_grad()
def test_few_step_solvers_land_near_a_long_ddim_run(tiny_setup):
    """On the tiny model (random weights, guidance 5 and 2): 10 solver steps are far closer to 200 DDIM
    steps than 10 DDIM steps are, and 25 solver steps closer than 50 DDIM steps."""
    model, x, denoise = tiny_setup
    def run(name, steps):
        return sample(denoise, x, SCHEDULES[name](model, steps), progress=False)
    reference = run("ddim", 200)
    ddim10 = relative_rmse(run("ddim", 10), reference)
    ddim50 = relative_rmse(run("ddim", 50), reference)
    for name in ("dpmpp-2m", "unipc"):
        solver10 = relative_rmse(run(name, 10), reference)
        solver25 = relative_rmse(run(name, 25), reference)
        print(f"{name}: 10 steps {solver10:.3f} (DDIM 10: {ddim10:.3f}), 25 steps {solver25:.3f} (DDIM 50: {ddim50:.3f})")
        assert solver10 < ddim10 / 2 and solver25 < ddim50


def test_a_batched_edit_is_the_edit_alone(tmp_path):
    """Each edit draws its inpainting noise from its own generator: the same numbers batched or alone
    (all edits of a batch used to share the first request's)."""
    pipe = MatFusePipeline.from_pretrained("tiny", device="cpu")
    rng = np.random.default_rng(0)
    files = {}
    for name, channels in (("diffuse", 3), ("normal", 3), ("roughness", 1), ("specular", 3)):
        files[name] = str(write_image(tmp_path / f"{name}.png", rng.random((32, 32, channels), np.float32)))
    edits = [MaterialRequest(prompt="moss", seed=seed, steps=3, resolution=32, edit_maps=("diffuse",),
                             edit_source_maps=files) for seed in (4, 9)]
    sources, masks = [read_maps(files)] * 2, [{"diffuse": np.ones((32, 32), np.float32)}] * 2
    batched = pipe._inpainting(edits, sources, masks, 4)
    alone = [pipe._inpainting([r], sources[:1], masks[:1], 4) for r in edits]
    for step in range(3):
        noise = batched.noise(step)
        for k in range(2):
            assert torch.equal(noise[k], alone[k].noise(step)[0])
    inputs = [read_inputs(r) for r in edits]
    together = pipe(edits, inputs, progress=False)
    apart = [pipe(r, given, progress=False) for r, given in zip(edits, inputs)]
    between_seeds = np.abs(apart[0].diffuse - apart[1].diffuse).mean()
    for t, a in zip(together, apart):  # the rest is float rounding (batch-size kernels), small beside a seed change
        assert np.abs(t.diffuse - a.diffuse).mean() < between_seeds / 20


def test_the_sampler_is_read_from_usd_and_validated(tmp_path):
    path = tmp_path / "s.usda"
    stage = Usd.Stage.CreateNew(str(path))
    for name, value in (("A", "dpmpp-2m"), ("B", "euler-typo"), ("C", None)):  # C: the schema's default
        prim = UsdGeom.Mesh.Define(stage, f"/{name}").GetPrim()
        prim.ApplyAPI("MatFuseRequestAPI")
        if value:
            prim.GetAttribute("matfuse:sampler").Set(value)
    stage.GetRootLayer().Save()
    scan = read_requests(Usd.Stage.Open(str(path)))
    assert {r.prim_path: r.sampler for r in scan.requests} == {"/A": "dpmpp-2m", "/C": "dpmpp-2m"}
    (err,) = scan.errors
    assert err.attribute == "matfuse:sampler" and "unknown sampler 'euler-typo'" in str(err)
    assert MaterialRequest(sampler="unipc").content_hash() != MaterialRequest().content_hash()
    opened = Usd.Stage.Open(str(path))
    fallback = opened.GetPrimAtPath("/C").GetAttribute("matfuse:sampler")
    assert fallback.Get() == "dpmpp-2m" and "ddim" in fallback.GetMetadata("allowedTokens")  # the schema declares it


@pytest.mark.parametrize("name", list(SCHEDULES))
@torch.no_grad()
def test_the_callback_observes_each_step_and_changes_nothing(tiny_setup, name):
    """Live previews: every step's x, t and x0 estimate, and the same result as without a callback."""
    model, x, denoise = tiny_setup
    seen = []
    with_callback = sample(denoise, x, SCHEDULES[name](model, 6), callback=seen.append, progress=False)
    assert torch.equal(with_callback, sample(denoise, x, SCHEDULES[name](model, 6), progress=False))
    assert [s["i"] for s in seen] == list(range(6)) and all(s["denoised"].shape == x.shape for s in seen)
    target = torch.randn_like(x)

    def oracle(z, t):  # the noise that makes x0 = target: the estimate must be the target
        a = model.alphas_cumprod[int(t)]
        return (z - a.sqrt() * target) / (1 - a).sqrt()
    estimates = []
    sample(oracle, x, SCHEDULES[name](model, 4), callback=lambda s: estimates.append(s["denoised"]), progress=False)
    for estimate in estimates:
        torch.testing.assert_close(estimate, target, atol=1e-4, rtol=1e-4)


def test_the_pipeline_passes_a_live_preview_callback(tiny_model):
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")
    request = MaterialRequest(prompt="oak", steps=3, resolution=64, seed=4)
    seen = []
    maps = pipe(request, progress=False, callback=seen.append)
    assert [s["i"] for s in seen] == [0, 1, 2]
    assert np.array_equal(maps.diffuse, pipe(request, progress=False).diffuse)
    preview = pipe.model.from_latent(seen[-1]["denoised"].float())  # decodes to packed maps
    assert preview.shape[-1] == 64
