"""Where the model runs and in what number format: the device, and the dtype `auto` picks.

Imported lazily here: torch, to resolve a device, and for a model's size its config and its UNet
built on the meta device (no weights read). A job settles both before it knows whether it will
generate anything (a batch's cache keys name the dtype).
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from .cache_folder import cache_dir, is_private

DTYPES = ("auto", "fp32", "bf16", "fp16", "int8")  # int8: the UNet's linear layers (model/int8.py)
PROBE_NAME = "dtype_probe.json"  # in the cache folder: {machine key: probe record}
BF16_MIN_SPEEDUP = 1.2  # what bf16 must win by, as a backend must (backends.py)
# A UNet above this many parameters is large: ONNX Runtime's copies of it cost more memory than
# its speed is worth (backends.py), and its linear layers are worth int8 where bf16 is not fast.
# Measured at the two sizes there are: the shipped UNet (11M) ran 1.11x slower in int8 than fp32 eager
# and 1.7x slower than fp32 on ONNX Runtime; the official one (395M) 1.30x faster in int8 than fp32
# eager, in 0.5 GB less (2-core AVX2 EPYC, docs/model.md).
LARGE_UNET_PARAMETERS = 100_000_000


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
    flags = _cpuinfo()
    return any(flag in flags.split() for flag in ("avx512_bf16", "amx_bf16")) if flags else None


def probe_key(threads: int) -> str:
    """The dtype probe's record name for this CPU and torch version at `threads` threads."""
    import torch

    return hashlib.sha256(f"{cpu_identity()}|{torch.__version__}|{threads}".encode()).hexdigest()[:16]


def probe_bf16() -> dict:
    """{"fp32_ms", "bf16_ms", "bf16"}: the UNet's two kinds of work, a 3x3 convolution and the
    feed-forward's matrix product at the official model's first width (320 channels, a 256²
    material's 32x32 latent), timed in fp32 and in bf16 at torch's thread count, best of three
    alternating rounds; "bf16" when it is BF16_MIN_SPEEDUP faster. Measured once per CPU, torch
    version and thread count, kept in the cache folder: a first command pays for it once. Jobs
    that start together measure under one lock: the first measures, the others read its record
    (a batch's cache keys name the dtype, so every job of a machine must settle on the same one)."""
    import torch
    from filelock import FileLock

    from ..textures import replacing

    key, path = probe_key(torch.get_num_threads()), cache_dir() / PROBE_NAME
    if not is_private(path.parent):  # a planted record would only slow a job: still, own ones only
        return _measure_bf16()
    with FileLock(str(path) + ".lock"):
        kept = _read_json(path)
        if isinstance(kept.get(key), dict) and {"fp32_ms", "bf16_ms", "bf16"} <= kept[key].keys():
            return kept[key]
        record = _measure_bf16()
        try:
            with replacing(path) as tmp:
                tmp.write_text(json.dumps({**kept, key: record}, indent=1, sort_keys=True))
        except OSError:
            pass
    return record


def _measure_bf16() -> dict:
    import torch

    times = {"fp32": [], "bf16": []}
    with torch.inference_mode():
        for _ in range(3):
            for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
                gen = torch.Generator().manual_seed(0)
                x = torch.randn(1, 320, 32, 32, generator=gen).to(dtype)
                w = torch.randn(320, 320, 3, 3, generator=gen).to(dtype) * 0.02
                tokens, ff = x.flatten(2).transpose(1, 2), torch.randn(320, 1280, generator=gen).to(dtype)
                start = time.perf_counter()
                torch.nn.functional.conv2d(x, w, padding=1)
                tokens @ ff
                times[name].append(time.perf_counter() - start)
            if times["bf16"][-1] > 5 * times["fp32"][-1]:  # emulated (45x slower on an AVX2 EPYC): settled
                break
    record = {"fp32_ms": round(min(times["fp32"]) * 1e3, 2), "bf16_ms": round(min(times["bf16"]) * 1e3, 2)}
    record["bf16"] = record["fp32_ms"] >= BF16_MIN_SPEEDUP * record["bf16_ms"]
    return record


def resolve_dtype(dtype: str, device: str = "auto", backend: str = "auto", unet_size: int | None = None) -> str:
    """"auto" on the CPU, unless the UNet must run on ONNX Runtime (fp32 only): bf16 where a probe
    finds this CPU's bf16 instructions fast (probe_bf16); else int8 for a large UNet (`unet_size`,
    its parameter count, above LARGE_UNET_PARAMETERS; None: not known, not large); else fp32. CPUs without bf16 instructions
    are not probed (torch emulates bf16 there, several times slower). Elsewhere fp32: GPUs
    included, until fp16 is measured on one.
    Measured on a 2-core EPYC with avx512_bf16 (docs/model.md): bf16 ran the shipped model's UNet
    as fast as ONNX Runtime at 256² and 1.1x it at 512², the official size 2.9x fp32 eager and
    1.8x ONNX Runtime, in less memory than either. The shipped model's eval figures stayed within
    noise of fp32 in bf16 and in int8."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
    if dtype != "auto":
        return dtype
    if backend == "onnx" or device not in ("auto", "cpu") or resolve_device(device).type != "cpu":
        return "fp32"
    if cpu_has_bf16() is not False and probe_bf16()["bf16"]:
        return "bf16"
    from .int8 import int8_available

    large = unet_size is not None and unet_size > LARGE_UNET_PARAMETERS
    return "int8" if large and int8_available() else "fp32"


def model_dtype(dtype: str, model: str | Path, device: str = "auto", backend: str = "auto") -> str:
    """resolve_dtype for the model `model` names ("default", a model folder or a preset), from its
    config alone: auto's choice depends on the UNet's size. A config that cannot be read counts as
    a UNet of unknown size (loading the model then says what is wrong with it)."""
    if dtype != "auto":
        return resolve_dtype(dtype)
    import torch

    from .checkpoint import CONFIG_NAME, DEFAULT_MODEL
    from .config import PRESETS, MatFuseConfig
    from .unet import UNet
    folder = DEFAULT_MODEL if model == "default" else Path(model)
    try:
        config = PRESETS[model]() if model in PRESETS else MatFuseConfig.load(folder / CONFIG_NAME)
        with torch.device("meta"):  # shapes only
            parameters = unet_parameters(UNet(config.unet))
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError, ZeroDivisionError, RuntimeError):
        parameters = None
    return resolve_dtype(dtype, device, backend, parameters)


def unet_parameters(unet) -> int:
    """The UNet module's parameter count (auto's measure of its size)."""
    return sum(p.numel() for p in unet.parameters())


def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def cpu_identity() -> str:
    """This CPU's model name and instruction flags ("" where /proc/cpuinfo cannot be read)."""
    lines = _cpuinfo().splitlines()
    cpu = next((line for line in lines if line.startswith("model name")), "")
    return f"{cpu}|{next((line for line in lines if line.startswith('flags')), '')}"


def _read_json(path: Path) -> dict:
    """The file's object; {} where it is missing, unreadable or not an object."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}
