"""Does a density-conditioned UNet know the scale it draws at? Its x0 error on held-out procedural
crops seen closer (`generate_crops`: seeds >= 1,000,000, the material rendered `density` times
larger and cut to the native size), told their true density against told density 1, by noise
level, with the caption's text condition and the wrap-around padding of tileable sampling. The
detail pass (strength 0.3) runs at t <= ~300; that is where the figure matters.

    python benchmarks/density_loss.py [--model default|MODEL_FOLDER|LDM_RUN_FOLDER] [--densities 1 2 4 8]
                                      [--seeds 8] [--crops 2]
"""

import argparse
from pathlib import Path

import torch

from matfuse_lab.data.procedural import generate_crops
from matfuse_usd.model.config import MatFuseConfig
from matfuse_usd.model.matfuse import MatFuseModel, circular_padding
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_lab.train.common import load_state

HELD_OUT_SEED = 1_000_000
TIMESTEPS = (50, 150, 300, 500, 800)

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default", help="a model folder or a `train ldm` run folder (its EMA)")
parser.add_argument("--densities", type=int, nargs="+", default=[1, 2, 4, 8])
parser.add_argument("--seeds", type=int, default=8)
parser.add_argument("--crops", type=int, default=2)
args = parser.parse_args()

torch.set_num_threads(2)
state = load_state(Path(args.model) / "state.pt") if Path(args.model, "state.pt").is_file() else None
if state:
    model = MatFuseModel(MatFuseConfig.from_dict(state["config"]))
    model.load_state_dict(state["ema"])
    print(f"{args.model}: EMA weights at step {state['step']}")
else:
    model = MatFusePipeline.from_pretrained(args.model, device="cpu").model
model = model.float().eval()
if not model.config.unet.density_condition:
    print("this model has no density condition: both columns are the same model, told nothing")

print(f"x0 MSE (scaled latents), {args.seeds} held-out seeds x {args.crops} crops per density;"
      " told the true density / told 1")
print("density " + "".join(f"  t {t:<14d}" for t in TIMESTEPS))
with torch.no_grad(), circular_padding(model.unet):
    for density in args.densities:
        samples = [s for i in range(args.seeds)
                   for s in generate_crops(HELD_OUT_SEED + i, density, args.crops, model.config.resolution)]
        n = len(samples)
        x0 = model.to_latent(torch.stack([torch.from_numpy(s.maps.to_packed()) for s in samples]))
        context = model.context(model.prompts.encode_image(torch.zeros(n, 3, 256, 256)),
                                model.prompts.encode_text([s.caption for s in samples]), torch.zeros(n, 5, 3))
        sketch = model.sketch_encoder(torch.zeros(n, 1, 256, 256))
        noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(density))
        row = []
        for t in TIMESTEPS:
            a = model.alphas_cumprod[t]
            x_t, ts = a.sqrt() * x0 + (1 - a).sqrt() * noise, torch.full((n,), t)
            errors = []
            for told in (density, 1):
                x0_hat = model.predicted_x0(x_t, ts, model.denoise(x_t, ts, sketch, context, float(told)))
                errors.append(((x0_hat - x0) ** 2).mean().item())
            row.append(f"  {errors[0]:.4f} / {errors[1]:.4f}")
        print(f"{density:<7d} " + "".join(row), flush=True)
