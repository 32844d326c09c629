"""The official-size model's speed and peak memory against the official code's 50-step DDIM.

    python benchmarks/official_speed.py [--sizes 256 512] [--runs 3] [--threads 1] [--dtype auto fp32 bf16 int8]
                                        [--backends eager onnx] [--sampler dpmpp-2m] [--steps 12]

The `official` preset with random weights (speed and memory do not depend on the values), saved as
a model folder and loaded from it as a converted checkpoint is, and a random CLIP the size of
ViT-B/16 saved in a temporary folder, as the tests build a small one. Each
(size, dtype, backend) runs in its own process so that its peak RSS is its own; one warm-up material of 1
step (loads CLIP, allocates, and for onnx exports the UNet) precedes the timed ones. Prints the
median whole-material time (conditioning, sampling, decode), wall and CPU, the speed-up over the
official code and the peak RSS, against the official code's 50-step DDIM material, measured on this
kind of machine (2-core AMD EPYC), 1 thread, random weights, alternating processes with ours:
268 s wall and 225 s CPU at 256^2 (issue 42); 1,500 s wall at 512^2 (issue 17; no CPU time was
taken). Targets (issue 42): >= 8x at 256^2 and at 512^2 (CPU time against CPU time where the anchor
has one, wall against wall otherwise); peak RSS <= 2.2 GB at 256^2 and <= 3 GB at 512^2.
"""

import argparse
import itertools
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OFFICIAL = {256: {"wall": 268.0, "cpu": 225.0}, 512: {"wall": 1500.0}}  # seconds per material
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
    """This process's own peak RSS (VmHWM). Not ru_maxrss: across exec that keeps the RSS the parent
    had when it forked, and this script's parent has just made and saved the official model."""
    kib = next(line.split()[1] for line in Path("/proc/self/status").read_text().splitlines()
               if line.startswith("VmHWM:"))
    return int(kib) / 2**20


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


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--backends", nargs="+", default=["eager", "onnx"])
    parser.add_argument("--sampler", default="dpmpp-2m")
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--feature-cache", type=int, default=0)
    parser.add_argument("--dtype", nargs="+", default=["fp32"], choices=("auto", "fp32", "bf16", "int8"))
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        size, backend, clip, model = args.child
        print(json.dumps(child(int(size), backend, args.runs, args.threads, args.sampler, args.steps, clip, model,
                               args.feature_cache, args.dtype[0])))
        return
    print(f"official preset (random weights), {args.sampler} {args.steps} steps, {args.threads} "
          f"thread(s), feature cache {args.feature_cache}, median of {args.runs}")
    with tempfile.TemporaryDirectory() as work:
        clip, model = Path(work) / "clip", Path(work) / "official"
        build_clip(clip)
        save_random_official(model)
        for size, dtype, backend in itertools.product(args.sizes, args.dtype, args.backends):
            command = [sys.executable, __file__, "--runs", str(args.runs), "--threads", str(args.threads),
                       "--sampler", args.sampler, "--steps", str(args.steps), "--feature-cache",
                       str(args.feature_cache), "--dtype", dtype, "--child", str(size), backend, str(clip),
                       str(model)]
            out = subprocess.run(command, capture_output=True, text=True)
            if out.returncode:
                print(f"{size}^2 {dtype} {backend}: failed: {out.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            anchor = OFFICIAL.get(size, {})
            kind = "cpu" if "cpu" in anchor else "wall"
            ours = r["cpu"] if kind == "cpu" else r["seconds"]
            speedup = anchor[kind] / ours if anchor else None
            ratio = f", {speedup:.1f}x the official code ({kind} time)" if speedup else ""
            met = ""
            if size in TARGET_SPEEDUP and speedup:
                speed_ok = speedup >= TARGET_SPEEDUP[size]
                rss_ok = r["peak_gb"] <= TARGET_RSS_GB[size]
                met = (f" [speed >= {TARGET_SPEEDUP[size]:.0f}x: {'met' if speed_ok else 'MISSED'}; "
                       f"RSS <= {TARGET_RSS_GB[size]} GB: {'met' if rss_ok else 'MISSED'}]")
            chosen = f" ({r['precision']} {r['backend']})" if "auto" in (dtype, backend) else ""
            print(f"{size:>4}^2 {dtype} {backend:>5}{chosen}: median {r['seconds']:.1f} s wall (min {r['min']:.1f}, max "
                  f"{r['max']:.1f}), {r['cpu']:.1f} s CPU{ratio}; peak RSS {r['peak_gb']:.2f} GB (after loading, CLIP not yet: "
                  f"{r['loaded_gb']:.2f} GB); warm-up {r['warm_up']:.1f} s{met}")


if __name__ == "__main__":
    main()
