"""Where the model runs and in what number format: the device, and the dtype `auto` picks.

Only torch is imported here, and only to resolve a device: a job settles both before it knows
whether it will generate anything (a batch's cache keys name the dtype).
"""

from __future__ import annotations

from pathlib import Path

DTYPES = ("auto", "fp32", "bf16", "fp16")


def resolve_device(device: str = "auto"):
    """-> the torch.device: "auto" is CUDA, else MPS, else the CPU."""
    import torch

    if device == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if getattr(torch.backends, "mps", None) and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    return torch.device(device)


def device_problem(device: str) -> str | None:
    """Why `device` cannot run here (None when it can): a CUDA or MPS device this machine or this
    torch build lacks."""
    import torch

    kind, _, index = device.partition(":")
    if kind == "cuda":
        if not torch.cuda.is_available():
            build = "a CPU-only torch build" if torch.version.cuda is None else "no CUDA device visible"
            return f"{build} here (use cpu or auto)"
        if index and int(index) >= torch.cuda.device_count():
            return f"this machine has {torch.cuda.device_count()} CUDA device(s)"
    if kind == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        return "MPS is not available here (use cpu or auto)"
    return None


def cpu_has_bf16() -> bool | None:
    """Whether this CPU has bf16 instructions (AVX512-BF16 or AMX); None where it cannot be told.
    Without them torch emulates bf16: a 256² official-size material took over 15 min, not 3."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    return any(flag in flags.split() for flag in ("avx512_bf16", "amx_bf16"))


def resolve_dtype(dtype: str, device: str = "auto", backend: str = "auto") -> str:
    """"auto" is bf16 on a CPU with bf16 instructions, unless the UNet must run on ONNX Runtime
    (fp32 only), and fp32 elsewhere (GPUs included, until fp16 is measured on one). Measured on a
    2-core EPYC with avx512_bf16 (docs/model.md): bf16 ran the shipped model's UNet as fast as ONNX
    Runtime at 256² and 1.1x it at 512², the official size 2.9x fp32 eager and 1.8x ONNX Runtime,
    in less memory than either; the shipped model's eval figures stayed within noise of fp32."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
    if dtype != "auto":
        return dtype
    if backend == "onnx" or device not in ("auto", "cpu") or not cpu_has_bf16():
        return "fp32"
    return "bf16" if resolve_device(device).type == "cpu" else "fp32"
