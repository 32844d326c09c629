"""The runtime's own UNet (model/unet.py) against diffusers' UNet2DConditionModel, per step, with the
same weights, in one process, alternating (the machine's speed drifts).

    python benchmarks/unet_vs_diffusers.py [--model matfuse_usd/weights/default] [--size 256] [--runs 7]

Prints the median milliseconds of one guided step (batch 2) for each, in fp32 and in bf16
autocast where the CPU has bf16, and the ratio; the outputs are checked equal first.
"""

import argparse
import statistics
import time
from pathlib import Path

import torch
from diffusers import UNet2DConditionModel

from matfuse_usd.model.checkpoint import diffusers_unet_config, from_pretrained
from matfuse_usd.model.devices import cpu_has_bf16

REPO = Path(__file__).resolve().parents[1]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", default=str(REPO / "matfuse_usd" / "weights" / "default"))
    parser.add_argument("--size", type=int, default=256, help="map size in pixels (the latent is 1/8)")
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    model = from_pretrained(args.model)
    ours = model.unet.eval()
    theirs = UNet2DConditionModel.from_config(diffusers_unet_config(model.config.unet)).eval()
    theirs.load_state_dict(ours.state_dict())
    c = model.config.unet
    side = args.size // model.config.vq.downsample
    gen = torch.Generator().manual_seed(0)
    x, t = torch.randn(2, c.in_channels, side, side, generator=gen), torch.tensor([500, 500])
    context = torch.randn(2, 3, c.context_dim, generator=gen)
    runs = {"ours": lambda: ours(x, t, context).sample,
            "diffusers": lambda: theirs(x, t, encoder_hidden_states=context).sample}
    dtypes = [torch.float32] + ([torch.bfloat16] if cpu_has_bf16() else [])
    for dtype in dtypes:
        autocast = torch.autocast("cpu", dtype, enabled=dtype != torch.float32)
        with torch.no_grad(), autocast:
            assert torch.equal(runs["ours"](), runs["diffusers"]()), "the two UNets disagree"
            times = {name: [] for name in runs}
            for _ in range(args.runs):
                for name, step in runs.items():
                    start = time.perf_counter()
                    step()
                    times[name].append(time.perf_counter() - start)
        ms = {name: 1000 * statistics.median(v) for name, v in times.items()}
        print(f"{args.size}^2 {str(dtype).removeprefix('torch.'):9s} ours {ms['ours']:7.1f} ms, diffusers "
              f"{ms['diffusers']:7.1f} ms a step (median of {args.runs}); ours / diffusers {ms['ours'] / ms['diffusers']:.2f}")


if __name__ == "__main__":
    main()
