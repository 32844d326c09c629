"""The converter + our model reproduce the official MatFuse code's outputs on its own tiny checkpoint.

Reads the fixture set from $MATFUSE_OFFICIAL_FIXTURES (default ../shared/fixtures/official); sampler
settings come from the set's tiny-config.json and every shape from its tensors.
"""

import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from matfuse_usd.model.checkpoint import convert_official, load_state, read_checkpoint
from matfuse_usd.model.config import from_official
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.sampling import Conditioning, Inpainting, ddim_sample

from .conftest import FIXTURES

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

SET = Path(os.environ.get("MATFUSE_OFFICIAL_FIXTURES", FIXTURES / "official"))
FORWARD_TOL = 1e-5  # single forward passes: max abs difference over max(1, max |reference|)
RUN_TOL = 1e-4  # relative to the tensor's largest magnitude, whole sampling runs


@pytest.fixture(scope="module")
def official():
    config_json = json.loads((SET / "tiny-config.json").read_text())
    config = from_official(config_json)
    model = MatFuseModel(config)
    load_state(model, convert_official(read_checkpoint(SET / "tiny-official.ckpt"), config), "fixture")
    torch.set_num_threads(2)
    return model.eval(), load_file(str(SET / "tiny-reference.safetensors")), config_json["sampler"]


def max_abs(a, b):
    """The difference in units of the reference's scale (float32 rounding grows with the values:
    a decode whose output reaches 3.8 differs by 1.2e-5 between CPU kernels of other widths)."""
    return ((a - b).abs().max() / max(1.0, b.abs().max().item())).item()


def rel(a, b):
    return ((a - b).abs().max() / b.abs().max()).item()


def test_safetensors_and_ckpt_agree():
    a = read_checkpoint(SET / "tiny-official.ckpt")
    b = read_checkpoint(SET / "tiny-official.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@torch.no_grad()
def test_vq_round_trip(official):
    model, ref, _ = official
    h = model.vq.pre_quant(ref["vq_in"])
    assert max_abs(h, ref["vq_prequant"]) <= FORWARD_TOL
    latent, _, indices = model.vq.quantize(h)
    assert torch.equal(indices, ref["vq_indices"])
    assert max_abs(latent, ref["vq_latent"]) <= FORWARD_TOL
    assert max_abs(model.vq.decode(latent), ref["vq_out"]) <= FORWARD_TOL


@torch.no_grad()
def test_unet_noise_prediction(official):
    model, ref, _ = official
    x, c = ref["unet_x"], model.config.vq.latent_channels
    eps = model.denoise(x[:, :c], ref["unet_t"], x[:, c:], ref["unet_ctx"])
    assert max_abs(eps, ref["unet_out"]) <= FORWARD_TOL
    assert max_abs(eps, ref["unet_apply_out"]) <= FORWARD_TOL


@torch.no_grad()
def test_condition_encoders(official):
    model, ref, _ = official
    assert max_abs(model.sketch_encoder(ref["sketch_in"]), ref["sketch_feat"]) <= FORWARD_TOL
    assert max_abs(model.palette_encoder(ref["palette_in"]), ref["palette_emb"]) <= FORWARD_TOL
    assert max_abs(model.sketch_encoder(torch.zeros_like(ref["sketch_in"][:1])), ref["ddim_uc_sketch_feat"]) <= FORWARD_TOL
    assert max_abs(model.palette_encoder(torch.zeros_like(ref["palette_in"][:1])), ref["ddim_uc"][:, 2]) <= FORWARD_TOL


def conditions(ref):
    return Conditioning(ref["ddim_c"], ref["ddim_sketch_feat"]), Conditioning(ref["ddim_uc"], ref["ddim_uc_sketch_feat"])


def test_timesteps_and_alphas(official):
    model, ref, sampler = official
    scheduler = model.scheduler()
    scheduler.set_timesteps(sampler["ddim_steps"])
    assert scheduler.timesteps.tolist() == ref["ddim_step_t"].tolist()
    assert sorted(scheduler.timesteps.tolist()) == ref["ddim_timesteps"].tolist()
    alphas = scheduler.alphas_cumprod
    assert torch.allclose(alphas[scheduler.timesteps.flip(0)].double(), ref["ddim_alphas"], rtol=0, atol=1e-7)
    assert float(scheduler.final_alpha_cumprod) == pytest.approx(float(ref["ddim_alphas_prev"][0]), abs=1e-7)


def test_guided_ddim_run(official):
    model, ref, sampler = official
    cond, uncond = conditions(ref)
    x0 = ddim_sample(model, ref["ddim_xT"], cond, uncond, sampler["ddim_steps"],
                     sampler["unconditional_guidance_scale"], progress=False)
    assert rel(x0, ref["ddim_x0"]) <= RUN_TOL
    with torch.no_grad():
        maps = model.vq.decode(x0)
        assert rel(maps, ref["ddim_maps"]) <= RUN_TOL
        assert rel(model.vq.decode_circular_pad(x0), ref["ddim_maps_circpad"]) <= RUN_TOL


@torch.no_grad()
def test_ddim_step_by_step(official):
    """Each step from the official inputs: eps to 1e-5, the update to float precision."""
    model, ref, sampler = official
    cond, uncond = conditions(ref)
    scheduler = model.scheduler()
    scheduler.set_timesteps(sampler["ddim_steps"])
    s = sampler["unconditional_guidance_scale"]
    for i, t in enumerate(scheduler.timesteps):
        x = ref["ddim_step_x_in"][i]
        tt = torch.full((x.shape[0],), int(t))
        e_u = model.denoise(x, tt, uncond.sketch_feat, uncond.context)
        e_c = model.denoise(x, tt, cond.sketch_feat, cond.context)
        assert max_abs(e_u, ref["ddim_step_eps_uncond"][i]) <= FORWARD_TOL
        assert max_abs(e_c, ref["ddim_step_eps_cond"][i]) <= FORWARD_TOL
        e = ref["ddim_step_eps_uncond"][i] + s * (ref["ddim_step_eps_cond"][i] - ref["ddim_step_eps_uncond"][i])
        out = scheduler.step(e, t, x, eta=0.0)
        assert rel(out.pred_original_sample, ref["ddim_step_pred_x0"][i]) <= 1e-5
        assert rel(out.prev_sample, ref["ddim_step_x_out"][i]) <= 1e-5


def test_volumetric_inpainting_run(official):
    model, ref, sampler = official
    cond, uncond = conditions(ref)
    inpaint = Inpainting(ref["inpaint_x0"], ref["inpaint_mask"], lambda i: ref["inpaint_noise"][i])
    result = ddim_sample(model, ref["ddim_xT"], cond, uncond, sampler["ddim_steps"],
                         sampler["unconditional_guidance_scale"], inpaint=inpaint, progress=False)
    assert rel(result, ref["inpaint_result"]) <= RUN_TOL
    with torch.no_grad():
        assert rel(model.vq.decode(result), ref["inpaint_maps"]) <= RUN_TOL
