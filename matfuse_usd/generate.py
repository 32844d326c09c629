"""The main job: every request of a scene through the model, into a materials layer beside it.

USD -> requests -> model -> maps -> USD; this module only wires the stages together.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import __version__
from .model.pipeline import MatFusePipeline
from .request import MaterialRequest, RequestError
from .usd.requests import read_requests
from .usd.scene import open_scene
from .usd.writer import GeneratedMaterial, OutputPaths, write_output


@dataclass
class Overrides:
    """Command-line values; each wins over the prim's attribute when given."""
    model: str | None = None
    steps: int | None = None
    guidance: float | None = None
    seed: int | None = None

    def apply(self, request: MaterialRequest) -> MaterialRequest:
        changes = {"model": self.model, "steps": self.steps, "guidance_scale": self.guidance, "seed": self.seed}
        return dataclasses.replace(request, **{k: v for k, v in changes.items() if v is not None})


@dataclass
class GenerateResult:
    output: OutputPaths | None
    lines: list[str] = field(default_factory=list)  # one per generated request
    errors: list[str] = field(default_factory=list)  # one per failed request


def generate_scene(scene: str | Path, out_dir: str | Path, overrides: Overrides = Overrides(),
                   device: str = "auto", dtype: str = "fp32", max_resolution: int = 2048,
                   progress: bool = True, pipelines: dict | None = None) -> GenerateResult:
    stage = open_scene(scene)
    scan = read_requests(stage, max_resolution=max_resolution)
    result = GenerateResult(output=None, errors=[str(e) for e in scan.errors])
    requests = [overrides.apply(r) for r in scan.requests]
    pipelines = {} if pipelines is None else pipelines
    generated: list[GeneratedMaterial] = []
    for model_name in dict.fromkeys(r.model for r in requests):
        batch = [r for r in requests if r.model == model_name]
        try:
            if model_name not in pipelines:
                pipelines[model_name] = MatFusePipeline.from_pretrained(model_name, device=device, dtype=dtype)
            pipe = pipelines[model_name]
        except Exception as err:  # a missing or broken model fails its requests, not the others
            result.errors += [f"{stage.GetRootLayer().realPath}: {r.prim_path}: matfuse:model: {err}" for r in batch]
            continue
        for request, maps, seconds in _run(pipe, batch, progress, result.errors):
            generated.append(GeneratedMaterial(request, maps, provenance(request, pipe.model_id)))
            result.lines.append((request.prim_path, seconds))
    if generated:
        result.output = write_output(stage, out_dir, generated)
        result.lines = [f"{prim} -> {result.output.materials[prim]} ({seconds:.1f} s)" for prim, seconds in result.lines]
    return result


def provenance(request: MaterialRequest, model_id: str, **extra) -> dict:
    """What the Material's customData["matfuse"] records of how it was made."""
    return {"requestHash": request.content_hash(), "model": model_id, "seed": request.seed, "steps": request.steps,
            "guidanceScale": request.guidance_scale, "packageVersion": __version__, "prim": request.prim_path,
            "prompt": request.prompt, **extra}


def _run(pipe: MatFusePipeline, batch: list[MaterialRequest], progress: bool, errors: list[str]):
    """Yields (request, maps, seconds); a batch that fails is retried one request at a time."""
    start = time.perf_counter()
    try:
        maps = pipe(batch, progress=progress)
    except Exception:
        for request in batch:
            one = time.perf_counter()
            try:
                yield request, pipe(request, progress=progress), time.perf_counter() - one
            except Exception as err:
                errors.append(str(RequestError(str(err), prim=request.prim_path)))
        return
    per_request = (time.perf_counter() - start) / max(len(batch), 1)
    for request, m in zip(batch, maps):
        yield request, m, per_request
