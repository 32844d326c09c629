"""Where the UNet runs: eager PyTorch, or ONNX Runtime on the CPU.

    unet = unet_backend(model, "onnx")   # (latent, t, sketch_feat, context) -> output, as model.denoise

`onnx` exports the model's own UNet for each new set of input shapes and padding mode (a tileable
request exports with circular padding) and keeps the sessions for the pipeline's life; an export
takes about 2 s for the shipped model. benchmarks/backends.py measures every backend against eager
(channels_last and torch.compile too, which did not win by the 1.2x a backend must).
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from .matfuse import MatFuseModel

BACKENDS = ("auto", "eager", "onnx")


class _Forward(nn.Module):
    """A module whose forward is `function(module, *inputs)`, for the exporter."""

    def __init__(self, module: nn.Module, function: Callable):
        super().__init__()
        self.module, self.function = module, function

    def forward(self, *inputs):
        return self.function(self.module, *inputs)


def export_onnx(module: nn.Module, function: Callable, inputs: tuple, path: Path) -> Callable[..., torch.Tensor]:
    """Export `function(module, *inputs)` at these input shapes to `path`; -> a function running it
    in ONNX Runtime on torch tensors, with as many threads as torch uses."""
    import onnxruntime

    names = [f"input{i}" for i in range(len(inputs))]
    with warnings.catch_warnings():  # the tracer warns of every shape-dependent branch it fixes
        warnings.simplefilter("ignore")
        torch.onnx.export(_Forward(module, function).eval(), inputs, str(path), input_names=names,
                          output_names=["output"], dynamo=False)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    # Idle threads sleep rather than spin: between UNet calls torch needs the same cores.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def run(*tensors: torch.Tensor) -> torch.Tensor:
        feed = {name: t.detach().contiguous().cpu().numpy() for name, t in zip(names, tensors)}
        return torch.from_numpy(session.run(None, feed)[0])
    return run


class OnnxUNet:
    """model.denoise in ONNX Runtime: one exported graph per input shapes and padding mode."""

    def __init__(self, model: MatFuseModel):
        self.model = model
        self.folder = tempfile.TemporaryDirectory(prefix="matfuse-onnx-")
        self.sessions: dict[tuple, Callable] = {}

    def __call__(self, latent, t, sketch_feat, context) -> torch.Tensor:
        inputs = (latent.float(), t, sketch_feat.float(), context.float())
        circular = any(m.padding_mode == "circular" for m in self.model.unet.modules() if isinstance(m, nn.Conv2d))
        key = tuple(tuple(x.shape) for x in inputs) + (circular,)
        if key not in self.sessions:
            path = Path(self.folder.name) / f"unet{len(self.sessions)}.onnx"
            self.sessions[key] = export_onnx(self.model, MatFuseModel.denoise, inputs, path)
        return self.sessions[key](*inputs).to(latent.device)


# Exporting holds the UNet two or three times over and ONNX Runtime keeps its own copy: the official
# UNet (395M parameters) peaked at 7.5 GB on onnx against 3.4 GB eager, for a 1.27x faster material.
AUTO_ONNX_MAX_PARAMETERS = 100_000_000


def resolve_backend(backend: str, device: torch.device, dtype: torch.dtype, unet: nn.Module | None = None) -> str:
    """"auto" is onnx where it runs (a CPU, fp32, onnxruntime installed) and the UNet is small enough
    to hold twice (<= AUTO_ONNX_MAX_PARAMETERS), eager elsewhere."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    runs_onnx = device.type == "cpu" and dtype == torch.float32
    if backend == "onnx" and not runs_onnx:
        raise ValueError("the onnx backend runs fp32 on the CPU only; use backend 'eager' for "
                         f"{device.type} / {str(dtype).removeprefix('torch.')}")
    if backend == "auto":
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            runs_onnx = False
        small = unet is None or sum(p.numel() for p in unet.parameters()) <= AUTO_ONNX_MAX_PARAMETERS
        return "onnx" if runs_onnx and small else "eager"
    return backend


def unet_backend(model: MatFuseModel, backend: str) -> Callable[..., torch.Tensor]:
    """-> a function like `model.denoise` that runs on `backend` ("eager" or "onnx")."""
    return OnnxUNet(model) if backend == "onnx" else model.denoise
