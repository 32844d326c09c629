"""Training losses and the diffusion model's training targets."""

import dataclasses

import pytest
import torch

from matfuse_usd.model.config import PRESETS
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_lab.train.ldm import loss_weights
from matfuse_lab.train.losses import colour_l1, per_map_l1


def test_colour_l1_sees_block_colours_not_detail():
    target = torch.rand(2, 12, 32, 32) * 2 - 1
    # a +-0.3 checkerboard keeps every 8x8 block's mean colour: large per-pixel L1, no colour error
    checker = 0.3 * (torch.arange(32)[:, None] + torch.arange(32)[None]).remainder(2).mul(2).sub(1).float()
    detail = target + checker
    assert per_map_l1(detail, target) > 0.07 and colour_l1(detail, target) < 1e-6
    bluer = target.clone()
    bluer[:, 2] += 0.2  # the diffuse map's blue channel
    assert abs(colour_l1(bluer, target).item() - 0.2 / 3) < 1e-5
    redder_normal = target.clone()
    redder_normal[:, 3] += 0.2  # other maps do not count
    assert colour_l1(redder_normal, target) == 0
    greener_specular = target.clone()
    greener_specular[:, 10] += 0.3  # the specular map's green channel, seen by its own term alone
    assert colour_l1(greener_specular, target) == 0
    assert abs(colour_l1(greener_specular, target, map_index=3).item() - 0.3 / 3) < 1e-5


def test_ldm_loss_weights_favour_high_noise_up_to_the_cap():
    alphas = MatFuseModel(PRESETS["tiny"]()).alphas_cumprod
    assert torch.equal(loss_weights(alphas, 1.0), torch.ones(len(alphas)))  # the paper's plain loss
    w = loss_weights(alphas, 20.0)
    assert abs(w.mean().item() - 1) < 1e-5
    assert torch.all(w[1:] >= w[:-1])  # more noise, more weight
    assert abs((w[-1] / w[0]).item() - 20 * alphas[0].item()) < 1e-3  # capped at 20 x the t = 0 weight 1/a_0


@pytest.mark.parametrize("prediction", ["epsilon", "v_prediction"])
def test_training_target_is_what_diffusers_ddim_reads(prediction):
    """A UNet that outputs its training target exactly gives back x0, in our x0 estimate and in DDIM's."""
    config = PRESETS["tiny"]()
    model = MatFuseModel(dataclasses.replace(config, schedule=dataclasses.replace(config.schedule,
                                                                                  prediction_type=prediction)))
    from diffusers import DDIMScheduler

    scheduler = model.scheduler()
    scheduler.set_timesteps(10)
    reference = DDIMScheduler(num_train_timesteps=1000, prediction_type=prediction)
    reference.alphas_cumprod = model.alphas_cumprod.clone()  # diffusers' velocity on the model's schedule
    gen = torch.Generator().manual_seed(0)
    x0, noise = torch.randn(2, 12, 8, 8, generator=gen), torch.randn(2, 12, 8, 8, generator=gen)
    for t in (1, 501, 901):
        ts = torch.full((2,), t)
        a = model.alphas_cumprod[t]
        x_t = a.sqrt() * x0 + (1 - a).sqrt() * noise
        target = model.training_target(x0, noise, ts)
        if prediction == "v_prediction":
            assert torch.allclose(target, reference.get_velocity(x0, noise, ts), atol=1e-5)
        else:
            assert torch.equal(target, noise)
        assert torch.allclose(model.predicted_x0(x_t, ts, target), x0, atol=1e-3)
        assert torch.allclose(scheduler.step(target, t, x_t).pred_original_sample, x0, atol=1e-3)


def test_unknown_prediction_type_is_refused():
    config = PRESETS["tiny"]()
    config.schedule.prediction_type = "sample"
    with pytest.raises(ValueError, match="prediction_type"):
        MatFuseModel(config)
