"""The official-size model's speed and peak memory beside the official code's, measured in one run.

    python benchmarks/official_speed.py [--sizes 256 512] [--rounds 3] [--threads 1]
        [--dtype auto fp32 bf16 int8] [--backends eager onnx] [--sampler dpmpp-2m] [--steps 8]
        [--official-steps 256:50 512:5] [--official-deps FOLDER]

Ours: the `official` preset with random weights (speed and memory do not depend on the values),
saved as a model folder and loaded from it as a converted checkpoint is, with a random CLIP the size
of ViT-B/16; one warm-up material of 1 step (loads CLIP, allocates, exports for onnx) precedes the
timed one. The official code: `../shared/official-code/run_official.py` (its own random weights,
DDIM 50, guidance 5, as its app makes a material). Each side runs in a fresh process, alternating,
`--rounds` times; medians of CPU time, wall time and peak RSS, and the ratios. Where the official
run is cut to fewer steps (`--official-steps 512:5`) its 50-step figures are extrapolated from its
median step, and the output says so (the official DDIM schedule fails at some counts, e.g. 3:
1000 // 3 overruns its table; 2, 5 and 10 run). The official code's imports (omegaconf, einops, kornia, ftfy,
matplotlib; torch and transformers are ours) go in a folder of their own:

    .venv/bin/python -m pip install --no-deps --target benchmarks/.official-deps omegaconf==2.3.0 \
        antlr4-python3-runtime==4.9.3 einops kornia kornia_rs ftfy wcwidth matplotlib contourpy cycler \
        fonttools kiwisolver pyparsing python-dateutil

Targets (issue 57): >= 8x in CPU time at 256^2 and 512^2; peak RSS <= 2.2 GB at 256^2, <= 3 GB at 512^2.
"""

import argparse
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from matfuse_usd.limits import DEFAULT_STEPS

REPO = Path(__file__).resolve().parents[1]
OFFICIAL_RUNNER = REPO.parent / "shared" / "official-code" / "run_official.py"
OFFICIAL_DEPS = Path(__file__).resolve().parent / ".official-deps"
TARGET_SPEEDUP = {256: 8.0, 512: 8.0}
TARGET_RSS_GB = {256: 2.2, 512: 3.0}


def build_clip(folder: Path) -> None:
    """A randomly initialised CLIP with ViT-B/16's shapes and a tiny letter tokenizer."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPProcessor, CLIPTokenizerFast

    letters = "abcdefghijklmnopqrstuvwxyz"
    symbols = ["<|startoftext|>", "<|endoftext|>", "[UNK]", *letters, *(c + "</w>" for c in letters)]
    tok = Tokenizer(models.BPE(vocab={s: i for i, s in enumerate(symbols)}, merges=[], unk_token="[UNK]",
                               end_of_word_suffix="</w>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    folder.mkdir(parents=True, exist_ok=True)
    tok.save(str(folder / "tokenizer.json"))
    tokenizer = CLIPTokenizerFast(tokenizer_file=str(folder / "tokenizer.json"), bos_token="<|startoftext|>",
                                  eos_token="<|endoftext|>", unk_token="[UNK]", pad_token="<|endoftext|>")
    config = CLIPConfig(text_config=dict(vocab_size=49408, hidden_size=512, intermediate_size=2048,
                                         num_hidden_layers=12, num_attention_heads=8, max_position_embeddings=77,
                                         eos_token_id=1, bos_token_id=0),
                        vision_config=dict(hidden_size=768, intermediate_size=3072, num_hidden_layers=12,
                                           num_attention_heads=12, image_size=224, patch_size=16),
                        projection_dim=512)
    CLIPModel(config).save_pretrained(folder)
    CLIPProcessor(image_processor=CLIPImageProcessor(size={"shortest_edge": 224}, crop_size=224),
                  tokenizer=tokenizer).save_pretrained(folder)


def save_random_official(folder: Path) -> None:
    import torch

    from matfuse_usd.model.checkpoint import save_pretrained
    from matfuse_usd.model.config import official
    from matfuse_usd.model.matfuse import MatFuseModel
    torch.manual_seed(0)
    save_pretrained(MatFuseModel(official()), folder)


def peak_rss_gb() -> float:
    """This process's own peak RSS (VmHWM) in GB (10^9 bytes, as the targets). Not ru_maxrss: across
    exec that keeps the RSS the parent had when it forked, and this script's parent has just made and
    saved the official model."""
    kib = next(line.split()[1] for line in Path("/proc/self/status").read_text().splitlines()
               if line.startswith("VmHWM:"))
    return int(kib) * 1024 / 1e9


def child(size: int, backend: str, runs: int, threads: int, sampler: str, steps: int, clip: str,
          model: str, feature_cache: int, dtype: str) -> dict:
    import dataclasses

    import torch

    from matfuse_usd.model.pipeline import MatFusePipeline
    from matfuse_usd.request import MaterialRequest

    torch.set_num_threads(threads)
    pipe = MatFusePipeline.from_pretrained(model, clip_dir=clip, device="cpu", backend=backend,
                                           feature_cache=feature_cache, dtype=dtype)
    loaded = peak_rss_gb()
    request = MaterialRequest(prompt="worn red bricks", palette=((0.6, 0.2, 0.1), (0.5, 0.5, 0.5)),
                              resolution=size, guidance_scale=5.0, seed=0, sampler=sampler, steps=steps)
    start = time.perf_counter()
    pipe(dataclasses.replace(request, steps=1), progress=False)
    warm_up = time.perf_counter() - start
    times, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        pipe(request, progress=False)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return {"seconds": statistics.median(times), "min": min(times), "max": max(times), "warm_up": warm_up,
            "cpu": statistics.median(cpu),
            "loaded_gb": loaded, "peak_gb": peak_rss_gb(), "precision": pipe.precision, "backend": pipe.backend}


def official(size: int, steps: int, threads: int, deps: Path) -> dict:
    """One official material in a fresh process -> {"cpu", "wall", "peak_gb", "extrapolated"}: its
    50-step figures, from `steps` steps plus (50 - steps) median steps where it was cut short."""
    env = {**os.environ, "PYTHONPATH": str(deps)}
    out = subprocess.run([sys.executable, str(OFFICIAL_RUNNER), str(size), "--steps", str(steps), "--threads",
                          str(threads)], capture_output=True, text=True, env=env)
    if out.returncode:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "no output")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    rest = 50 - steps
    return {"cpu": r["gen_cpu_s"] + rest * r["step_cpu_median_s"], "wall": r["gen_wall_s"] + rest * r["step_median_s"],
            "peak_gb": r["peak_rss_gb"] * 2**30 / 1e9, "extrapolated": rest > 0}  # the runner's figure is GiB


def ours(size: int, dtype: str, backend: str, args, clip: Path, model: Path) -> dict:
    command = [sys.executable, __file__, "--runs", "1", "--threads", str(args.threads), "--sampler", args.sampler,
               "--steps", str(args.steps), "--feature-cache", str(args.feature_cache), "--dtype", dtype, "--child",
               str(size), backend, str(clip), str(model)]
    out = subprocess.run(command, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "no output")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=1, help=argparse.SUPPRESS)  # a child's materials
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--backends", nargs="+", default=["eager", "onnx"])
    parser.add_argument("--sampler", default="dpmpp-2m")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    parser.add_argument("--feature-cache", type=int, default=0)
    parser.add_argument("--dtype", nargs="+", default=["auto"], choices=("auto", "fp32", "bf16", "int8"))
    parser.add_argument("--official-steps", nargs="+", default=["256:50", "512:5"],
                        help="SIZE:STEPS the official runs take (fewer than 50: extrapolated)")
    parser.add_argument("--official-deps", default=str(OFFICIAL_DEPS))
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        size, backend, clip, model = args.child
        print(json.dumps(child(int(size), backend, args.runs, args.threads, args.sampler, args.steps, clip, model,
                               args.feature_cache, args.dtype[0])))
        return
    official_steps = {int(k): int(v) for k, v in (item.split(":") for item in args.official_steps)}
    print(f"ours: official preset (random weights), {args.sampler} {args.steps} steps; official code: DDIM 50; "
          f"{args.threads} thread(s), fresh processes alternating, median of {args.rounds} rounds")
    with tempfile.TemporaryDirectory() as work:
        clip, model = Path(work) / "clip", Path(work) / "official"
        build_clip(clip)
        save_random_official(model)
        for size in args.sizes:
            configs = list(itertools.product(args.dtype, args.backends))
            theirs, mine = [], {c: [] for c in configs}
            for _ in range(args.rounds):
                for config in configs:
                    try:
                        mine[config].append(ours(size, *config, args, clip, model))
                    except RuntimeError as err:
                        print(f"{size}^2 {config}: failed: {err}")
                try:
                    theirs.append(official(size, official_steps.get(size, 50), args.threads, Path(args.official_deps)))
                except RuntimeError as err:
                    print(f"{size}^2 official code: failed: {err} (its imports: see this script's docstring)")
            if not theirs:
                continue
            med = lambda rows, key: statistics.median(r[key] for r in rows)  # noqa: E731
            o_cpu, o_wall, o_rss = med(theirs, "cpu"), med(theirs, "wall"), med(theirs, "peak_gb")
            note = f" (extrapolated from {official_steps.get(size)} steps)" if theirs[0]["extrapolated"] else ""
            print(f"{size:>4}^2 official code: {o_cpu:.1f} s CPU, {o_wall:.1f} s wall{note}; peak RSS {o_rss:.2f} GB")
            for (dtype, backend), rows in mine.items():
                if not rows:
                    continue
                cpu, wall, rss = med(rows, "cpu"), med(rows, "seconds"), med(rows, "peak_gb")
                speed_ok, rss_ok = o_cpu / cpu >= TARGET_SPEEDUP[size], rss <= TARGET_RSS_GB[size]
                chosen = f" ({rows[0]['precision']} {rows[0]['backend']})" if "auto" in (dtype, backend) else ""
                print(f"{size:>4}^2 ours {dtype} {backend}{chosen}: {cpu:.1f} s CPU ({o_cpu / cpu:.1f}x: "
                      f"{'met' if speed_ok else 'MISSED'} >= {TARGET_SPEEDUP[size]:.0f}x), {wall:.1f} s wall "
                      f"({o_wall / wall:.1f}x); peak RSS {rss:.2f} GB ({'met' if rss_ok else 'MISSED'} <= "
                      f"{TARGET_RSS_GB[size]} GB)")


if __name__ == "__main__":
    main()
