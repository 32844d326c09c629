"""Median time of one 256x256 material, 50 DDIM steps with classifier-free guidance (a prompt and a palette).

    python benchmarks/generate_speed.py [--model default|FOLDER] [--runs 5] [--device cpu] [--sampler ddim --steps 50]
"""

import argparse
import statistics
import time

import torch

from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.request import MaterialRequest

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default")
parser.add_argument("--runs", type=int, default=5)
parser.add_argument("--steps", type=int, default=50)
parser.add_argument("--sampler", default="ddim")
parser.add_argument("--device", default="cpu")
parser.add_argument("--dtype", default="fp32")
args = parser.parse_args()

pipe = MatFusePipeline.from_pretrained(args.model, device=args.device, dtype=args.dtype)
request = MaterialRequest(prompt="worn red bricks", palette=((0.6, 0.2, 0.1), (0.5, 0.5, 0.5)), resolution=256,
                          steps=args.steps, sampler=args.sampler, guidance_scale=5.0, seed=0)
pipe(request, progress=False)  # warm-up: loads the text encoder, allocates
times = []
for i in range(args.runs):
    start = time.perf_counter()
    pipe(request, progress=False)
    times.append(time.perf_counter() - start)
print(f"model {args.model} ({pipe.model_id}), device {pipe.device}, dtype {args.dtype}, threads {torch.get_num_threads()}")
print(f"256x256, {args.sampler} {args.steps} steps, guidance 5: median {statistics.median(times):.2f} s over {args.runs} runs "
      f"(min {min(times):.2f}, max {max(times):.2f})")
