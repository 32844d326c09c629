"""Architecture choices of the shipped preset's VQ: no mid-block attention, replicate padding."""

import dataclasses

import pytest
import torch

from matfuse_usd.model.config import MatFuseConfig, small, tiny
from matfuse_usd.model.vq import MultiEncoderVQ

from .conftest import uneven_tiny_config


def test_mid_attention_is_a_config_choice():
    """The shipped preset's VQ is fully convolutional; configs written before the flag keep attention."""
    old = tiny().to_dict()
    del old["vq"]["mid_attention"], old["vq"]["padding"]
    config = MatFuseConfig.from_dict(old).vq
    assert config.mid_attention and config.padding == "zeros"
    assert any(".mid_block.attentions." in k for k in MultiEncoderVQ(tiny().vq).state_dict())
    assert not any(".mid_block.attentions." in k for k in MultiEncoderVQ(small().vq).state_dict())


@torch.no_grad()
def test_replicate_padding_makes_a_constant_map_independent_of_size():
    """With zero padding a constant map's GroupNorm statistics come from its borders, so the same
    material reconstructs differently at 32² and 96²; with replicate padding it does not."""
    def spread(padding):
        torch.manual_seed(0)
        vq = MultiEncoderVQ(dataclasses.replace(small().vq, padding=padding)).eval()
        colour = torch.tensor([0.3, -0.2, 0.5] * 4).view(1, 12, 1, 1)
        centre = [vq.decode(vq.pre_quant(colour.expand(1, 12, n, n)))[0, :, n // 2, n // 2] for n in (32, 96)]
        return float((centre[0] - centre[1]).abs().max())

    assert spread("replicate") < 1e-3
    assert spread("zeros") > 1e-2


def test_tiling_wraps_replicate_convolutions_and_restores_them():
    from torch import nn

    from matfuse_usd.model.matfuse import circular_padding
    vq = MultiEncoderVQ(small().vq)
    modes = lambda: {c.padding_mode for c in vq.decoder.modules() if isinstance(c, nn.Conv2d) and c.padding != (0, 0)}
    assert modes() == {"replicate"}
    with circular_padding(vq.decoder):
        assert modes() == {"circular"}
    assert modes() == {"replicate"}


def test_commitment_forms():
    """Legacy (the official training) weights the codebook term by beta; the VQ-VAE form the commitment."""
    from matfuse_usd.model.vq import Codebook
    for legacy, z_weight in ((True, 1.0), (False, 0.25)):
        torch.manual_seed(0)
        codebook = Codebook(8, 3, legacy=legacy)
        z = torch.randn(1, 3, 2, 2, requires_grad=True)
        zq, loss, _ = codebook(z)
        loss.backward()
        expected = z_weight * 2 * (z - zq).detach() / z.numel()
        assert torch.allclose(z.grad, expected, atol=1e-7)


@torch.no_grad()
def test_eight_groups_keep_a_colour_shift_through_the_encoder():
    """With 32 groups on 32 channels (an instance norm) a new encoder nearly erases a colour shift of
    the diffuse map before the latent; with the preset's 8 groups the shift survives."""
    from matfuse_lab.data.procedural import generate

    def colour_signal(groups):
        torch.manual_seed(0)
        encoder = MultiEncoderVQ(dataclasses.replace(small().vq, norm_groups=groups)).encoders[0].eval()
        # Woven fabric: mid-range colours the shift does not clamp (a bare metal's near-black would).
        diffuse = torch.from_numpy(generate(1_000_000, 64, family="woven_fabric").maps.to_packed()[:3])[None]
        shifted = (diffuse + torch.tensor([0.5, 0.0, -0.5]).view(1, 3, 1, 1)).clamp(-1, 1)
        a, b = encoder(diffuse), encoder(shifted)
        return float((b - a).mean((2, 3)).pow(2).mean().sqrt() / a.std((2, 3)).mean())

    eight, thirty_two = colour_signal(8), colour_signal(32)
    assert eight > 0.5 and eight > 5 * thirty_two



@torch.no_grad()
def test_per_map_latent_widths():
    """Each map's encoder writes its own slice of the latent, whatever its width."""
    config = uneven_tiny_config()
    assert config.vq.latent_channels == 10
    assert [(s.start, s.stop) for s in config.vq.latent_slices] == [(0, 4), (4, 7), (7, 9), (9, 10)]
    assert MatFuseConfig.from_dict(config.to_dict()) == config  # the JSON form round-trips
    torch.manual_seed(0)
    vq = MultiEncoderVQ(config.vq).eval()
    assert [c.embedding.weight.shape[1] for c in vq.codebooks] == [4, 3, 2, 1]
    maps = torch.rand(1, 12, 32, 32) * 2 - 1
    latent = vq.encode(maps)
    assert latent.shape == (1, 10, 4, 4) and vq.decode(latent).shape == (1, 12, 32, 32)
    changed = maps.clone()
    changed[:, 6:9] = -changed[:, 6:9]  # the roughness map only
    moved = (vq.encode(changed) - latent).abs().amax(dim=(0, 2, 3))
    assert (moved[7:9] > 0).all() and (moved[:7] == 0).all() and (moved[9:] == 0).all()


def test_latent_widths_must_fit_the_unet():
    with pytest.raises(ValueError, match="one value per map"):
        uneven_tiny_config(embed_dim=(4, 4))
    broken = uneven_tiny_config().to_dict()
    broken["unet"]["out_channels"] = 12
    with pytest.raises(ValueError, match="UNet's in/out channels must be 14/10"):
        MatFuseConfig.from_dict(broken)
