"""Feature caching (DeepCache): the shallow branch is wired as the whole UNet is, and runs where asked."""

import pytest
import torch

from matfuse_usd.cache import cache_key
from matfuse_usd.model.config import small, tiny
from matfuse_usd.model.feature_cache import CachedUNet
from matfuse_usd.model.matfuse import MatFuseModel
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def _inputs(model, batch=2, side=12):
    torch.manual_seed(1)
    return (torch.randn(batch, 12, side, side), torch.tensor([700] * batch), torch.randn(batch, 4, side, side),
            torch.randn(batch, 3, model.config.unet.context_dim))


@pytest.mark.parametrize("config", [tiny, small], ids=["attention-at-the-top", "no-attention-at-the-top"])
def test_the_shallow_branch_on_fresh_deep_features_is_the_whole_unet(config):
    torch.manual_seed(0)
    model = MatFuseModel(config()).eval()
    x, t, sketch, context = _inputs(model)
    cached = CachedUNet(model, interval=2)
    with torch.no_grad():
        whole = model.denoise(x, t, sketch, context)
        first, second = cached(x, t, sketch, context), cached(x, t, sketch, context)  # full, then shallow
        third = cached(x + 1, t, sketch, context)  # full again: new deep features
        assert torch.equal(first, whole)
        assert (second - whole).abs().max() < 1e-5
        assert (third - model.denoise(x + 1, t, sketch, context)).abs().max() < 1e-5


def test_the_whole_unet_runs_every_interval_calls(monkeypatch):
    model = MatFuseModel(tiny()).eval()
    cached = CachedUNet(model, interval=3)
    full_calls = []
    original = cached.full
    monkeypatch.setattr(cached, "full", lambda *a: full_calls.append(cached.calls) or original(*a))
    with torch.no_grad():
        for _ in range(7):
            cached(*_inputs(model))
    assert full_calls == [1, 4, 7]  # calls 0, 3 and 6 (counted after the call began)


def test_a_cached_run_stays_near_the_uncached_one_and_is_recorded(tiny_model):
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")
    request = MaterialRequest(prompt="granite", steps=12, seed=5, sampler="dpmpp-2m", priors="off")  # the maps as made
    plain = pipe(request, progress=False)
    other_seed = pipe(MaterialRequest(prompt="granite", steps=12, seed=6, sampler="dpmpp-2m", priors="off"), progress=False)
    pipe.feature_cache = 2
    cached = pipe(request, progress=False)
    for name, image in plain.items():
        assert abs(getattr(cached, name) - image).mean() < abs(getattr(other_seed, name) - image).mean(), name
    assert cache_key(request, str(tiny_model), 2) != cache_key(request, str(tiny_model))
