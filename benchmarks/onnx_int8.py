"""ONNX Runtime's int8 dynamic quantization of the UNet against its fp32 graph, per step.

    python benchmarks/onnx_int8.py [--model matfuse_usd/weights/default] [--size 256] [--batch 2] [--runs 7]

Exports the model's UNet (model.denoise) at one shape, quantizes it with
`onnxruntime.quantization.quantize_dynamic` (int8 weights, uint8 activations) twice: the MatMul and
Gemm nodes only, and every node it handles (Conv as ConvInteger too). Prints each graph's median
milliseconds a call, alternating, and its mean absolute error relative to fp32's output. A
candidate for CPUs without bf16, where fp32 is the only fast dtype.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from matfuse_usd.model.backends import _export
from matfuse_usd.model.checkpoint import from_pretrained
from matfuse_usd.model.matfuse import MatFuseModel

REPO = Path(__file__).resolve().parents[1]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", default=str(REPO / "matfuse_usd" / "weights" / "default"))
    parser.add_argument("--size", type=int, default=256, help="map size in pixels")
    parser.add_argument("--batch", type=int, default=2, help="UNet batch (2: one guided request)")
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    import onnxruntime
    from onnxruntime.quantization import QuantType, quantize_dynamic

    model = from_pretrained(args.model).eval()
    c, side = model.config.unet, args.size // model.config.vq.downsample
    gen = torch.Generator().manual_seed(0)
    latent = c.in_channels - model.config.conditions.sketch_channels
    inputs = (torch.randn(args.batch, latent, side, side, generator=gen), torch.full((args.batch,), 500),
              torch.randn(args.batch, model.config.conditions.sketch_channels, side, side, generator=gen),
              torch.randn(args.batch, 3, c.context_dim, generator=gen))
    with tempfile.TemporaryDirectory() as folder:
        graphs = {"fp32": Path(folder) / "fp32.onnx"}
        _export(model, MatFuseModel.denoise, inputs, graphs["fp32"])
        for name, ops in (("int8 MatMul/Gemm", ["MatMul", "Gemm"]), ("int8 all", None)):
            graphs[name] = Path(folder) / f"{name.replace(' ', '_').replace('/', '_')}.onnx"
            quantize_dynamic(str(graphs["fp32"]), str(graphs[name]), weight_type=QuantType.QInt8,
                             op_types_to_quantize=ops)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        sessions = {name: onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
                    for name, path in graphs.items()}
        feed = {f"input{i}": x.numpy() for i, x in enumerate(inputs)}
        outputs = {name: s.run(None, feed)[0] for name, s in sessions.items()}
        times = {name: [] for name in sessions}
        for _ in range(args.runs):
            for name, session in sessions.items():
                start = time.perf_counter()
                session.run(None, feed)
                times[name].append(time.perf_counter() - start)
    reference = np.abs(outputs["fp32"]).mean()
    for name in sessions:
        error = np.abs(outputs[name] - outputs["fp32"]).mean() / reference
        print(f"{args.size}^2 batch {args.batch} {name:17s} {1000 * statistics.median(times[name]):7.1f} ms a call "
              f"(median of {args.runs}), mean |error| / mean |fp32| {error:.4f}")


if __name__ == "__main__":
    main()
