"""Per-call speed of the UNet and the VQ decoder under each CPU backend, as ratios to eager PyTorch.

    python benchmarks/backends.py [--model default|official|FOLDER] [--size 256] [--batch 2] [--runs 7]
                                  [--compile] [--threads N]

Backends: eager (the reference), bf16 (eager, the UNet's convolutions held in bf16 under autocast,
as `--dtype bf16` runs it; on CPUs with bf16 instructions), int8 (eager, the transformer blocks'
linear layers in int8, as `--dtype int8` runs it), channels_last (NHWC weights and activations),
onnx (ONNX Runtime on a graph exported for these shapes) and, with --compile, torch.compile (inductor; its compile time
is printed apart). The UNet runs a guided step's batch (`--batch` 2 = one material, [uncond; cond]);
the decoder one material. Runs alternate between backends so drift on a shared machine hits all
alike; prints medians, min-max, the largest difference from eager, and the speed-up.
Rule (issue 17): ship a backend behind `--backend` only where it wins by >= 1.2x.
"""

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import torch

from matfuse_usd.model.backends import export_onnx
from matfuse_usd.model.int8 import int8_available, quantize_linears
from matfuse_usd.model.matfuse import store_autocast_weights
from matfuse_usd.model.devices import cpu_has_bf16
from matfuse_usd.model.pipeline import MatFusePipeline

parser = argparse.ArgumentParser()
parser.add_argument("--model", default="default")
parser.add_argument("--clip-dir", default=None, help="CLIP folder, for --model official")
parser.add_argument("--size", type=int, default=256)
parser.add_argument("--batch", type=int, default=2)
parser.add_argument("--runs", type=int, default=7)
parser.add_argument("--compile", action="store_true")
parser.add_argument("--threads", type=int, default=None)
args = parser.parse_args()
if args.threads:
    torch.set_num_threads(args.threads)

model = MatFusePipeline.from_pretrained(args.model, device="cpu", clip_dir=args.clip_dir).model
config = model.config
latent = args.size // config.vq.downsample
torch.manual_seed(0)
x = torch.randn(args.batch, config.unet.in_channels, latent, latent)
t = torch.full((args.batch,), 500, dtype=torch.long)
context = torch.randn(args.batch, 3, config.unet.context_dim)
z = torch.randn(1, config.vq.latent_channels, latent, latent)


def unet_eager(x, t, context):
    return model.unet(x, t, encoder_hidden_states=context).sample


work = tempfile.TemporaryDirectory()
candidates = {"unet": {"eager": (unet_eager, (x, t, context))},
              "decoder": {"eager": (model.vq.decode, (z,))}}

with torch.no_grad():
    # channels_last: a copy of the model, so eager keeps its own layout.
    nhwc = copy.deepcopy(model).to(memory_format=torch.channels_last)
    candidates["unet"]["channels_last"] = (
        lambda x, t, c: nhwc.unet(x, t, encoder_hidden_states=c).sample,
        (x.to(memory_format=torch.channels_last), t, context))
    candidates["decoder"]["channels_last"] = (nhwc.vq.decode, (z.to(memory_format=torch.channels_last),))

    if cpu_has_bf16():
        low = copy.deepcopy(model)
        store_autocast_weights(low.unet, torch.bfloat16)

        def unet_bf16(x, t, c):
            with torch.autocast("cpu", dtype=torch.bfloat16, cache_enabled=False):
                return low.unet(x, t, encoder_hidden_states=c).sample.float()
        candidates["unet"]["bf16"] = (unet_bf16, (x, t, context))

    if int8_available():
        int8 = copy.deepcopy(model)
        quantize_linears(int8.unet)
        candidates["unet"]["int8"] = (lambda x, t, c: int8.unet(x, t, encoder_hidden_states=c).sample, (x, t, context))

    exports = (("unet", model.unet, lambda unet, *a: unet(a[0], a[1], encoder_hidden_states=a[2]).sample,
                (x, t, context)),
               ("decoder", model.vq, type(model.vq).decode, (z,)))
    for part, module, function, inputs in exports:
        start = time.perf_counter()
        run = export_onnx(module, function, inputs, Path(work.name) / f"{part}.onnx")
        print(f"onnx export + session, {part}: {time.perf_counter() - start:.1f} s")
        candidates[part]["onnx"] = (run, inputs)

    if args.compile:
        for part, fn in (("unet", unet_eager), ("decoder", model.vq.decode)):
            compiled = torch.compile(fn)
            inputs = candidates[part]["eager"][1]
            start = time.perf_counter()
            compiled(*inputs)
            print(f"torch.compile, {part}: {time.perf_counter() - start:.1f} s to compile")
            candidates[part]["compile"] = (compiled, inputs)

    print(f"model {args.model}, {args.size}^2 maps, UNet batch {args.batch}, threads {torch.get_num_threads()}, "
          f"{args.runs} runs each")
    for part, backends in candidates.items():
        reference = backends["eager"][0](*backends["eager"][1])
        times = {name: [] for name in backends}
        errors = {name: (fn(*inputs) - reference).abs().max().item() for name, (fn, inputs) in backends.items()}
        for _ in range(args.runs):
            for name, (fn, inputs) in backends.items():
                start = time.perf_counter()
                fn(*inputs)
                times[name].append(time.perf_counter() - start)
        eager = statistics.median(times["eager"])
        for name, ts in times.items():
            med = statistics.median(ts)
            print(f"{part:>7} {name:>13}: median {med * 1000:7.1f} ms (min {min(ts) * 1000:.1f}, max "
                  f"{max(ts) * 1000:.1f}), {eager / med:.2f}x eager, max |diff| {errors[name]:.1e}")
