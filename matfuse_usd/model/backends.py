"""Where the UNet and the VQ decoder run: eager PyTorch, or ONNX Runtime on the CPU.

    unet = unet_backend(model, "onnx")   # (latent, t, sketch_feat, context[, density]) -> output, as model.denoise
    decode = decoder_backend(model, "onnx")   # latent -> maps, as model.vq.decode

`onnx` exports the model's own UNet (and decoder) for each new set of input shapes and padding mode
(a tileable request exports with circular padding). An export takes 2-4 s, more than it saves on a
few materials, so exported graphs are kept in a cache folder ($MATFUSE_CACHE_DIR, else
$XDG_CACHE_HOME/matfuse_usd or ~/.cache/matfuse_usd; the newest CACHE_ENTRIES of its own entries
are kept, nothing else there is touched) under a
key of the weights, the shapes, the torch version, the code traced and the CPU (the entry keeps
ONNX Runtime's optimisation for it): a machine pays for each once.
benchmarks/backends.py measures every backend against eager (channels_last and torch.compile too,
which did not win by the 1.2x a backend must).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import json
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from ..textures import file_digest, is_stale_temp, read_json, temp_path
from . import autoencoder, layers, unet
from .cache_folder import cache_dir, is_private
from .devices import LARGE_UNET_PARAMETERS, cpu_identity, unet_parameters
from .int8 import Int8Linear
from .matfuse import MatFuseModel

BACKENDS = ("auto", "eager", "onnx")


class _Forward(nn.Module):
    """A module whose forward is `function(module, *inputs)`, for the exporter."""

    def __init__(self, module: nn.Module, function: Callable):
        super().__init__()
        self.module, self.function = module, function

    def forward(self, *inputs):
        return self.function(self.module, *inputs)


CACHE_ENTRIES = 16  # the shipped UNet is about 43 MB a graph


def export_onnx(module: nn.Module, function: Callable, inputs: tuple, path: Path) -> Callable[..., torch.Tensor]:
    """Export `function(module, *inputs)` at these input shapes to `path`; -> a function running it
    in ONNX Runtime on torch tensors, with as many threads as torch uses."""
    _export(module, function, inputs, path)
    return _session(path, len(inputs))


def _export(module: nn.Module, function: Callable, inputs: tuple, path: Path) -> None:
    with warnings.catch_warnings():  # the tracer warns of every shape-dependent branch it fixes
        warnings.simplefilter("ignore")
        torch.onnx.export(_Forward(module, function).eval(), inputs, str(path), input_names=_names(len(inputs)),
                          output_names=["output"], dynamo=False)


def _names(count: int) -> list[str]:
    return [f"input{i}" for i in range(count)]


def _options(optimized: bool = False):
    """`optimized`: the graph is one ONNX Runtime has already optimised (`_optimize`); not again."""
    import onnxruntime  # only for the onnx backend: eager runs without loading it

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    # Idle threads sleep rather than spin: between UNet calls torch needs the same cores.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if optimized:
        options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_DISABLE_ALL
    return options


def _session(path: Path, count: int, optimized: bool = False) -> Callable[..., torch.Tensor]:
    import onnxruntime  # only for the onnx backend: eager runs without loading it

    names = _names(count)
    session = onnxruntime.InferenceSession(str(path), _options(optimized), providers=["CPUExecutionProvider"])

    def run(*tensors: torch.Tensor) -> torch.Tensor:
        feed = {name: t.detach().contiguous().cpu().numpy() for name, t in zip(names, tensors)}
        return torch.from_numpy(session.run(None, feed)[0])
    return run


class OnnxGraphs:
    """`function(module, *inputs)` in ONNX Runtime: one graph `name` exported per input shapes and
    padding mode of `part` (the modules whose weights the graph holds), kept in the cache folder
    (or, where it cannot be written, a temporary one for this object's life). `code`: the functions
    and modules the graph traces, part of its cache key."""

    def __init__(self, name: str, module: nn.Module, function: Callable, part: tuple[nn.Module, ...],
                 code: tuple, cache: Path | None = None):
        self.name, self.module, self.function, self.part, self.code = name, module, function, part, code
        self.cache = (cache or cache_dir()) / "onnx"
        self._weights: str | None = None  # sha256 of the part's tensors, at the first export
        self._scratch: tempfile.TemporaryDirectory | None = None
        self.sessions: dict[tuple, Callable] = {}

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        circular = any(m.padding_mode == "circular" for p in self.part for m in p.modules() if isinstance(m, nn.Conv2d))
        key = tuple(tuple(x.shape) for x in inputs) + (circular,)
        if key not in self.sessions:
            self.sessions[key] = self._load_or_export(inputs, key)
        return self.sessions[key](*inputs).to(inputs[0].device)

    def _load_or_export(self, inputs: tuple, key: tuple) -> Callable:
        if not is_private(self.cache):  # a graph planted by another user would run here: not read
            return self._scratch_export(inputs)
        entry = self._entry(key)
        graph = entry / f"{self.name}.onnx"
        if graph.is_file():
            try:
                if _record(entry) != _read_record(entry):  # not as its exporter left it
                    raise ValueError(f"{entry}: its files do not match their record")
                session = _open(graph, len(inputs))
                os.utime(entry)  # recently used: pruned last
                return session
            except Exception:  # a damaged or altered entry is exported again
                shutil.rmtree(entry, ignore_errors=True)
        partial = temp_path(entry)  # a folder: large graphs come in parts
        try:
            partial.mkdir(parents=True, exist_ok=True)
            _export(self.module, self.function, inputs, partial / graph.name)
            _optimize(partial / graph.name)
            (partial / RECORD).write_text(json.dumps(_record(partial), sort_keys=True))
            os.replace(partial, entry)  # fails, harmlessly, where another process got there first
        except OSError:
            pass
        finally:
            shutil.rmtree(partial, ignore_errors=True)
        if not graph.is_file():  # no cache folder to be had
            return self._scratch_export(inputs)
        _prune(self.cache)
        return _open(graph, len(inputs))

    def _scratch_export(self, inputs: tuple) -> Callable:
        """A graph in a temporary folder of this object's own, for its life."""
        self._scratch = self._scratch or tempfile.TemporaryDirectory(prefix="matfuse-onnx-")
        return export_onnx(self.module, self.function, inputs,
                           Path(self._scratch.name) / f"{self.name}{len(self.sessions)}.onnx")

    def _entry(self, key: tuple) -> Path:
        if self._weights is None:
            digest = hashlib.sha256()
            for part in self.part:
                for name, tensor in part.state_dict().items():
                    digest.update(name.encode())
                    digest.update(tensor.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy())
            self._weights = digest.hexdigest()
        code = "".join(inspect.getsource(c) for c in self.code)
        blob = json.dumps({"graph": self.name, "weights": self._weights, "inputs": key, "torch": torch.__version__,
                           "code": code, "cpu": cpu_identity()})  # the optimised graph is this CPU's (_optimize)
        return self.cache / hashlib.sha256(blob.encode()).hexdigest()[:32]


class OnnxUNet(OnnxGraphs):
    """model.denoise in ONNX Runtime."""

    def __init__(self, model: MatFuseModel, cache: Path | None = None):
        super().__init__("unet", model, MatFuseModel.denoise, (model.unet,), (MatFuseModel.denoise, unet, layers),
                         cache)
        self.model = model

    def __call__(self, latent, t, sketch_feat, context, density: float = 1.0) -> torch.Tensor:
        inputs = (latent.float(), t, sketch_feat.float(), context.float())
        if self.model.config.unet.density_condition:  # an input of the graph, not a constant of it
            inputs += (torch.full((latent.shape[0],), float(density)),)
        return super().__call__(*inputs)


class OnnxDecoder(OnnxGraphs):
    """model.vq.decode in ONNX Runtime: (B, 12, h, w) latent -> (B, 12, 8h, 8w) maps."""

    def __init__(self, model: MatFuseModel, cache: Path | None = None):
        vq = model.vq
        super().__init__("decoder", vq, type(vq).decode, (vq.post_quant_conv, vq.decoder),
                         (type(vq).decode, autoencoder, layers), cache)

    def __call__(self, latent: torch.Tensor) -> torch.Tensor:
        return super().__call__(latent.float())


RECORD = "record.json"  # {file: sha256} of an entry's files, written by its exporter
RECORD_LIMIT = 1 << 16  # bytes
_KEY = re.compile(r"[0-9a-f]{32}")  # an entry's name (OnnxGraphs._entry)


def optimized_path(graph: Path) -> Path:
    return graph.with_suffix(".optimized.onnx")


def _optimize(graph: Path) -> None:
    """Saves ONNX Runtime's optimisation of `graph` (its fusions and this CPU's NCHWc layouts) beside
    it, so that a later process opens it without optimising again: 82 ms against 263 ms for the
    shipped UNet on a 2-core EPYC. A graph that comes in parts (over 2 GB) is left as it is."""
    import onnxruntime  # only for the onnx backend: eager runs without loading it

    if any(p.name != graph.name for p in graph.parent.iterdir()):
        return
    options = _options()
    options.optimized_model_filepath = str(optimized_path(graph))
    options.log_severity_level = 3  # its notice that the file is fit for this CPU only: the key names the CPU
    try:
        onnxruntime.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])
    except Exception:  # not saved (a full disk): the graph is opened as exported, optimised each time
        optimized_path(graph).unlink(missing_ok=True)


def _open(graph: Path, count: int) -> Callable[..., torch.Tensor]:
    if optimized_path(graph).is_file():
        return _session(optimized_path(graph), count, optimized=True)
    return _session(graph, count)


def _record(entry: Path) -> dict[str, str]:
    return {p.name: file_digest(p) for p in sorted(entry.iterdir()) if p.name != RECORD and p.is_file()}


def _read_record(entry: Path) -> dict | None:
    """The entry's record, where it is a regular file of a record's size (a FIFO or /dev/zero in its
    place would block or never end)."""
    record = read_json(entry / RECORD, RECORD_LIMIT)
    return record if isinstance(record, dict) else None


def _is_entry(path: Path) -> bool:
    """Whether `path` is an entry this cache made: a real folder named by a key, whose record lists
    exactly the files it holds. Only these are ever pruned; anything else found is left alone."""
    if not (_KEY.fullmatch(path.name) and path.is_dir() and not path.is_symlink()):
        return False
    record = _read_record(path)
    try:
        return record is not None and set(record) == {p.name for p in path.iterdir()} - {RECORD}
    except OSError:
        return False


def _prune(folder: Path) -> None:
    """Keep the CACHE_ENTRIES most recently used graphs; drop the half exports of killed processes."""
    try:
        children = list(folder.iterdir())
        entries = sorted((p for p in children if _is_entry(p)), key=lambda p: p.stat().st_mtime, reverse=True)
        stale = [p for p in children if p.name.startswith(".") and _KEY.fullmatch(p.name[1:33]) and is_stale_temp(p)]
    except OSError:
        return
    for path in entries[CACHE_ENTRIES:] + stale:
        shutil.rmtree(path, ignore_errors=True)


# Exporting holds the UNet two or three times over and ONNX Runtime keeps its own copy: the official
# UNet (395M parameters) peaked at 7.5 GB on onnx against 3.4 GB eager, for a 1.27x faster material:
# `auto` keeps a large UNet (devices.LARGE_UNET_PARAMETERS) off it.


def resolve_backend(backend: str, device: torch.device, dtype: torch.dtype, unet: nn.Module | None = None) -> str:
    """"auto" is onnx where it runs (a CPU, fp32, onnxruntime installed) and the UNet is small enough
    to hold twice (not over LARGE_UNET_PARAMETERS), eager elsewhere."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    int8 = unet is not None and any(isinstance(m, Int8Linear) for m in unet.modules())
    runs_onnx = device.type == "cpu" and dtype == torch.float32 and not int8
    if backend == "onnx" and not runs_onnx:
        raise ValueError("the onnx backend runs fp32 on the CPU only; use backend 'eager' for "
                         f"{device.type} / {'int8' if int8 else str(dtype).removeprefix('torch.')}")
    if backend == "auto":
        runs_onnx = runs_onnx and importlib.util.find_spec("onnxruntime") is not None  # not imported: 0.3 s
        small = unet is None or unet_parameters(unet) <= LARGE_UNET_PARAMETERS
        return "onnx" if runs_onnx and small else "eager"
    return backend


def unet_backend(model: MatFuseModel, backend: str) -> Callable[..., torch.Tensor]:
    """-> a function like `model.denoise` that runs on `backend` ("eager" or "onnx")."""
    return OnnxUNet(model) if backend == "onnx" else model.denoise


def decoder_backend(model: MatFuseModel, backend: str) -> Callable[..., torch.Tensor]:
    """-> a function like `model.vq.decode` that runs on `backend`: the decoder goes where the UNet
    does (1.27x eager at 256², 1.80x at 512² for the shipped model on a 2-core AVX2 EPYC)."""
    return OnnxDecoder(model) if backend == "onnx" else model.vq.decode
