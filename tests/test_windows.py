"""Window diffusion (MultiDiffusion): windows cover the latent, blend back exactly, wrap when tileable."""

import pytest
import torch

from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.model.tiling import seam_ratio
from matfuse_usd.model.windows import WindowedUNet
from matfuse_usd.request import MaterialRequest

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def _pointwise(seen):
    """A stand-in UNet whose output at a pixel depends only on that pixel: any correct split and
    blend of windows gives back exactly what it gives on the whole latent."""
    def unet(latent, t, sketch, context):
        seen.append(tuple(latent.shape))
        return latent * 2 + sketch[:, :1] + t.view(-1, 1, 1, 1) * 1e-3 + context[:, :1, :1, None]
    return unet


@pytest.mark.parametrize("wrap", [False, True])
@pytest.mark.parametrize("shape", [(20, 20), (33, 17), (8, 40)])
def test_windows_cover_the_latent_and_blend_back_exactly(wrap, shape):
    torch.manual_seed(0)
    latent, sketch = torch.randn(4, 12, *shape), torch.randn(4, 4, *shape)
    t, context = torch.tensor([900, 900, 10, 10]), torch.randn(4, 3, 16)
    seen = []
    windowed = WindowedUNet(_pointwise(seen), size=8, overlap=2, wrap=wrap, windows_per_call=3)
    whole = _pointwise([])(latent, t, sketch, context)
    torch.testing.assert_close(windowed(latent, t, sketch, context), whole)
    assert all(h <= 8 and w <= 8 for *_, h, w in seen)  # the UNet never sees more than a window
    assert all(b <= 3 * 4 for b, *_ in seen)


def test_one_window_over_the_whole_latent_is_the_plain_unet(tiny_model):
    request = MaterialRequest(prompt="slate", resolution=64, steps=3, seed=2)
    plain = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")(request, progress=False)
    windowed = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager", window=8)
    for name, image in windowed(request, progress=False).items():
        assert (getattr(plain, name) == image).all(), name


def test_tileable_windows_tile(tiny_model):
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager", window=8)
    maps = pipe(MaterialRequest(prompt="tiles", resolution=192, extent=3.0, steps=4, seed=3,
                                    tileable=True), progress=False)
    for name, image in maps.items():
        assert seam_ratio(image) < 1.05, name  # 1.15-2.33 per map for the same request not tileable


def test_windows_refuse_feature_caching(tiny_model):
    with pytest.raises(ValueError, match="feature caching and window diffusion cannot be combined"):
        MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", window=8, feature_cache=2)
