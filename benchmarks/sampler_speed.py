"""Per-material time of each sampler against the paper's 50-step DDIM, and batched against one by one.

    python benchmarks/sampler_speed.py [--model default|FOLDER] [--runs 3] [--batch 20] [--backend auto]

One 256x256 material (a prompt and a palette, guidance 5) per run; prints the median of `--runs`
runs for each (sampler, steps) and its speed-up over DDIM-50, then a scene of `--batch` requests
(distinct seeds) generated in one call against one call per request (the default sampler and steps).
Targets (issue 17): one material <= 1.0 s on 2 cores; batched >= 2x one by one.
"""

import argparse
import dataclasses
import statistics
import time

import torch

from matfuse_usd.limits import DEFAULT_SAMPLER, DEFAULT_STEPS
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default")
parser.add_argument("--runs", type=int, default=3)
parser.add_argument("--batch", type=int, default=20)
parser.add_argument("--device", default="cpu")
parser.add_argument("--backend", default="auto", help="auto, eager or onnx (where the UNet runs)")
args = parser.parse_args()

pipe = MatFusePipeline.from_pretrained(args.model, device=args.device, backend=args.backend)
base = MaterialRequest(prompt="worn red bricks", palette=((0.6, 0.2, 0.1), (0.5, 0.5, 0.5)), resolution=256,
                       guidance_scale=5.0, seed=0)
# Warm-up: loads the text encoder, allocates, and (onnx) exports the UNet for one request and for a
# full batch (about 2 s per shape, once per process; not in the figures below).
pipe(dataclasses.replace(base, steps=2), progress=False)
pipe([dataclasses.replace(base, steps=2, seed=s) for s in range(pipe.batch_size)], progress=False)


def median_time(call, runs):
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times), max(times)


print(f"model {args.model} ({pipe.model_id}), device {pipe.device}, backend {pipe.backend}, "
      f"threads {torch.get_num_threads()}")
reference, medians = None, {}
for sampler, steps in (("ddim", 50), ("ddim", 12), ("dpmpp-2m", 12), ("dpmpp-2m", DEFAULT_STEPS), ("unipc", 8)):
    request = dataclasses.replace(base, sampler=sampler, steps=steps)
    med, lo, hi = median_time(lambda: pipe(request, progress=False), args.runs)
    reference = reference or med
    medians[sampler, steps] = med
    print(f"{sampler:>9} {steps:>2} steps: median {med:.2f} s (min {lo:.2f}, max {hi:.2f}) over {args.runs} runs, "
          f"{reference / med:.1f}x DDIM-50")
default = medians[DEFAULT_SAMPLER, DEFAULT_STEPS]
print(f"target: the default ({DEFAULT_SAMPLER} {DEFAULT_STEPS}) <= 1.0 s: {default:.2f} s, {'met' if default <= 1.0 else 'missed'}")

# Feature caching (DeepCache) runs the UNet eagerly: compared with the eager UNet without it.
eager = MatFusePipeline.from_pretrained(args.model, device=args.device, backend="eager")
eager(dataclasses.replace(base, steps=2), progress=False)
request = dataclasses.replace(base, sampler=DEFAULT_SAMPLER, steps=DEFAULT_STEPS)
for cache in (0, 2, 3):
    eager.feature_cache = cache
    med, lo, hi = median_time(lambda: eager(request, progress=False), args.runs)
    label = f"eager, feature cache {cache}" if cache else "eager, no feature cache"
    print(f" {DEFAULT_SAMPLER} {DEFAULT_STEPS} steps, {label}: median {med:.2f} s (min {lo:.2f}, max {hi:.2f}), "
          f"{reference / med:.1f}x DDIM-50 ({pipe.backend})")

scene = [dataclasses.replace(base, sampler=DEFAULT_SAMPLER, steps=DEFAULT_STEPS, seed=s) for s in range(args.batch)]
one_by_one, _, _ = median_time(lambda: [pipe(r, progress=False) for r in scene], 1)
batched, _, _ = median_time(lambda: pipe(scene, progress=False), 1)
print(f"{args.batch} requests, {DEFAULT_SAMPLER} {DEFAULT_STEPS} steps: one by one {one_by_one:.1f} s, batched {batched:.1f} s "
      f"({one_by_one / batched:.2f}x; batch size {pipe.batch_size}); target >= 2x: "
      f"{'met' if one_by_one / batched >= 2 else 'missed'}")
