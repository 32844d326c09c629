"""Median time of a 512x512 Teapot thumbnail once the shader cache is warm (stage opening not counted).

    python benchmarks/thumbnail_speed.py [--runs 5] [--size 512]
"""

import argparse
import statistics
import time
from pathlib import Path

from pxr import Usd

from matfuse_usd.preview.thumbnail import render_stage

TEAPOT = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "usd-wg" / "full_assets" / "Teapot" / "Teapot.usd"

parser = argparse.ArgumentParser()
parser.add_argument("--scene", default=str(TEAPOT))
parser.add_argument("--runs", type=int, default=5)
parser.add_argument("--size", type=int, default=512)
args = parser.parse_args()

stage = Usd.Stage.Open(args.scene)
render_stage(stage, args.size)  # warm: compiles (or loads cached) shaders, creates the GL context
times = []
for _ in range(args.runs):
    start = time.perf_counter()
    render_stage(stage, args.size)
    times.append(time.perf_counter() - start)
print(f"{Path(args.scene).name} {args.size}x{args.size}: median {statistics.median(times):.3f} s over {args.runs} runs "
      f"(min {min(times):.3f}, max {max(times):.3f})")
