"""Where a diffusion model's global colour comes from: its x0 estimate by noise level, with and without
the palette, and how well the lightness of palette-conditioned samples follows the palette.

- x0 MSE at t = 100 ... 980 on held-out latents (scaled, unit variance), unconditional and with the
  material's own palette, beside the MSE of predicting zero: a model worse than zero at high noise
  decides each sample's global colour by chance, whatever the conditions say. The UNet runs with
  the wrap-around padding of tileable sampling, the default request's.
- Lab lightness and a/b of the mean diffuse colour of palette-conditioned samples (25 DDIM steps,
  guidance 5, tileable as the default request) against the material's own: Pearson r per axis.

    python benchmarks/ldm_noise_levels.py [--model default|MODEL_FOLDER|LDM_RUN_FOLDER] [--count 12]
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from skimage.color import rgb2lab

from matfuse_lab.evaluate import held_out_materials, palette_delta_e, palette_requests
from matfuse_usd.model.config import MatFuseConfig
from matfuse_usd.model.matfuse import MatFuseModel, circular_padding
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_lab.train.common import load_state

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default", help="a model folder or a `train ldm` run folder (its EMA)")
parser.add_argument("--count", type=int, default=12)
args = parser.parse_args()

state = load_state(Path(args.model) / "state.pt") if args.model != "default" else None
if state:
    model = MatFuseModel(MatFuseConfig.from_dict(state["config"]))
    model.load_state_dict(state["ema"])
    pipe = MatFusePipeline(model, device="cpu")
    print(f"{args.model}: EMA weights at step {state['step']}")
else:
    pipe = MatFusePipeline.from_pretrained(args.model, device="cpu")
m = pipe.model

samples = held_out_materials(args.count)
n = len(samples)
with torch.no_grad(), circular_padding(m.unet):
    x0 = m.to_latent(torch.stack([torch.from_numpy(s.maps.to_packed()) for s in samples]))  # (N, 12, 32, 32)
    null = dict(image=m.prompts.encode_image(torch.zeros(n, 3, 256, 256)), text=m.prompts.encode_text([""] * n))
    sketch = m.sketch_encoder(torch.zeros(n, 1, 256, 256))
    palettes = {"unconditional": torch.zeros(n, 5, 3), "palette": torch.from_numpy(np.stack([s.palette for s in samples])).float()}
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
    print(f"x0 MSE of predicting zero: {(x0 ** 2).mean().item():.3f}")
    for t in (100, 300, 500, 700, 900, 980):
        a = m.alphas_cumprod[t]
        x_t = a.sqrt() * x0 + (1 - a).sqrt() * noise
        ts = torch.full((n,), t)
        row = []
        for name, palette in palettes.items():
            out = m.denoise(x_t, ts, sketch, m.context(null["image"], null["text"], palette))
            x0_hat = m.predicted_x0(x_t, ts, out)
            row.append(f"{name} {((x0_hat - x0) ** 2).mean().item():.3f}")
        print(f"t {t:4d}: x0 MSE " + ", ".join(row))


def mean_lab(rgb: np.ndarray) -> np.ndarray:
    return rgb2lab(np.clip(rgb, 0, 1).reshape(1, -1, 3).astype(np.float32)).reshape(-1, 3).mean(0)


out = pipe(palette_requests(samples, resolution=256, steps=25, guidance_scale=5.0), progress=False)
want = np.array([mean_lab(s.maps.diffuse) for s in samples])
got = np.array([mean_lab(o.diffuse) for o in out])
r = [np.corrcoef(want[:, k], got[:, k])[0, 1] for k in range(3)]
print(f"palette-conditioned samples: mean L {got[:, 0].mean():.1f} (materials {want[:, 0].mean():.1f}); "
      f"r(L) {r[0]:.2f}, r(a) {r[1]:.2f}, r(b) {r[2]:.2f}; palette dE "
      f"{np.mean([palette_delta_e(s.palette, o.diffuse) for s, o in zip(samples, out)]):.1f}")
