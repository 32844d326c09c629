"""Tiled VQ decoding and encoding equal the whole decode and encode: zero, replicate and circular
padding, mid attention."""

import contextlib

import pytest
import torch

from matfuse_usd.model import checkpoint
from matfuse_usd.model import tiled_vq as tiled
from matfuse_usd.model.config import small, tiny
from matfuse_usd.model.matfuse import circular_padding
from matfuse_usd.model.pipeline import DEFAULT_MODEL, MatFusePipeline
from matfuse_usd.model.vq import MultiEncoderVQ
from matfuse_usd.request import MaterialRequest
from matfuse_usd.textures import read_maps

from .conftest import FIXTURES

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def _vq(config):
    torch.manual_seed(0)
    vq = MultiEncoderVQ(config.vq).eval()
    for m in vq.modules():  # GroupNorms that are not the identity at initialisation
        if isinstance(m, torch.nn.GroupNorm):
            m.weight.data.normal_(1, 0.3)
            m.bias.data.normal_(0, 0.3)
    return vq


@pytest.mark.parametrize("config", [tiny, small], ids=["zeros-padding-mid-attention", "replicate-padding"])
@pytest.mark.parametrize("wrap", [False, True], ids=["plain", "circular"])
def test_tiles_decode_what_the_whole_latent_decodes(config, wrap):
    vq = _vq(config())
    latent = torch.randn(2, 12, 13, 10)  # neither side a multiple of the tile
    with torch.no_grad(), (circular_padding(vq.decoder) if wrap else contextlib.nullcontext()):
        whole = vq.decode(latent)
        for tile in (16, 40):
            assert (tiled.tiled_decode(vq, latent, tile) - whole).abs().max() < 1e-4


# Not circular with zeros padding: there the whole encoder's downsamplers pad right and bottom with
# zeros even under circular_padding, while tiles see the wrapped pixels (the truly periodic result).
@pytest.mark.parametrize("config, wrap", [(tiny, False), (small, False), (small, True)],
                         ids=["zeros-padding-mid-attention", "replicate-padding", "replicate-circular"])
def test_tiles_encode_what_the_whole_maps_encode(config, wrap):
    vq = _vq(config())
    maps = torch.rand(2, 12, 104, 80) * 2 - 1  # neither side a multiple of the tile
    with torch.no_grad(), (circular_padding(vq) if wrap else contextlib.nullcontext()):
        whole = vq.pre_quant(maps)
        for tile in (32, 48):
            assert (tiled.tiled_pre_quant(vq, maps, tile) - whole).abs().max() < 1e-4


def test_a_halo_one_pixel_short_shows_at_the_seams(monkeypatch):
    """The halo is what makes the tiles agree: the checks above could not pass without it."""
    vq = _vq(small())
    latent, maps = torch.randn(1, 12, 12, 12), torch.rand(1, 12, 96, 96) * 2 - 1
    halo = tiled._halo
    monkeypatch.setattr(tiled, "_halo", lambda stage, align=1: max(halo(stage, align) - align, 0))
    with torch.no_grad():
        assert (tiled.tiled_decode(vq, latent, 16) - vq.decode(latent)).abs().max() > 1e-3
        assert (tiled.tiled_pre_quant(vq, maps, 32) - vq.pre_quant(maps)).abs().max() > 1e-3


def test_the_pipeline_decodes_large_maps_in_tiles(tiny_model, monkeypatch):
    calls = []
    monkeypatch.setattr("matfuse_usd.model.matfuse.tiled_decode",
                        lambda *a: calls.append(a[2]) or tiled.tiled_decode(*a))
    request = MaterialRequest(prompt="slate", resolution=128, extent=2.0, steps=2, seed=4)  # one pass
    whole = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", vq_tile=None)(request, progress=False)
    assert calls == []
    in_tiles = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", vq_tile=64)(request, progress=False)
    assert calls == [64]
    for name, image in whole.items():
        assert abs(getattr(in_tiles, name) - image).max() < 1e-3, name


def test_statistics_tiles_are_a_spread_out_share_of_the_grid():
    tiles = tiled._statistics_tiles(256, 256, 64, align=2, sample=4)  # of 16 x 16 tiles of 16
    assert len(tiles) == 64 and all(y1 - y0 == 16 and x1 - x0 == 16 for y0, x0, y1, x1 in tiles)
    for axis in (0, 1):  # every row and column holds 4
        assert sorted(t[axis] for t in tiles) == sorted(list(range(0, 256, 16)) * 4)
    assert tiled._statistics_tiles(48, 256, 64, align=2, sample=4) == tiled._grid(48, 256, 64)  # 3 rows: all
    assert tiled._statistics_tiles(256, 256, 64, align=2, sample=1) == tiled._grid(256, 256, 64)


@pytest.mark.parametrize("name", ["castle_brick", "old_wood_floor", "asphalt_floor"])
def test_sampled_statistics_stay_close_to_the_exact_vq(name):
    """GroupNorm statistics from a quarter of the map, on the shipped VQ and a real material: not
    the exact encode and decode, but within 3 % of the maps' spread (statistics from the first tile
    alone are 13 to 97 % off). Every tile shares the one estimate, as in the exact path."""
    vq = checkpoint.from_pretrained(DEFAULT_MODEL).vq
    maps = torch.from_numpy(read_maps(FIXTURES / "real-materials" / name).to_packed())[None]  # (1, 12, 256, 256)
    with torch.no_grad():
        latent = vq.pre_quant(maps)
        for exact, sampled in ((latent, tiled.tiled_pre_quant(vq, maps, 64, sample=4)),
                               (vq.decode(latent), tiled.tiled_decode(vq, latent, 64, sample=4))):
            error = (sampled - exact).square().mean().sqrt() / exact.std()
            assert 1e-5 < error < 0.03, error


def test_a_decoder_held_in_bf16_decodes_in_tiles_what_it_decodes_whole():
    """A bf16 pipeline holds the decoder in bf16: `from_latent` decodes under autocast, in tiles too."""
    from matfuse_usd.model.matfuse import MatFuseModel, store_autocast_weights
    torch.manual_seed(0)
    model = MatFuseModel(small()).eval()
    model.vq = _vq(small())
    latent = torch.randn(1, 12, 13, 10) * model.config.schedule.scale_factor
    with torch.no_grad():
        exact = model.from_latent(latent)
        for layer in (model.vq.post_quant_conv, model.vq.decoder):
            store_autocast_weights(layer, torch.bfloat16)
        whole, tiles = model.from_latent(latent), model.from_latent(latent, tile=16)
    assert whole.dtype == tiles.dtype == torch.float32
    scale = exact.abs().max()  # bf16 rounding through a random decoder: 3-5 % at most, 0.3 % on average
    assert (whole - exact).abs().max() < 0.08 * scale and (tiles - whole).abs().max() < 0.08 * scale
    assert (tiles - whole).abs().mean() < 0.01 * scale
