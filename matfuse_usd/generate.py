"""`matfuse-usd generate`: every request of one scene into an output folder beside it (never the source)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .delivery import Delivery
from .errors import RequestError
from .job import JobOptions, iter_job, job_order, plan_job, run_job
from .model import photo
from .request import MaterialRequest
from .textures import image_size, write_image
from .usd.output import check_output_dir
from .usd.output_folder import OutputWriter
from .usd.scene import open_scene
from .usd.writer import OutputPaths, needed_bytes


@dataclass
class GenerateResult:
    output: OutputPaths | None
    lines: list[str] = field(default_factory=list)  # one per generated request
    errors: list[RequestError] = field(default_factory=list)  # one per failed request
    warnings: list[str] = field(default_factory=list)  # composition problems, unknown attributes


def generate_scene(scene: str | Path, out_dir: str | Path, options: JobOptions = JobOptions(),
                   progress: bool = True, pipelines: dict | None = None,
                   delivery: Delivery = Delivery()) -> GenerateResult:
    """Raises SceneError (the scene cannot be opened) or OutputError (the output folder cannot take
    the run: refused before generating, or a write failed and the previous output stands)."""
    stage = open_scene(scene)
    out = check_output_dir(out_dir, stage.GetRootLayer().realPath)  # before any work: a bad --out costs nothing
    plan = plan_job(stage, options)
    result = GenerateResult(output=None, errors=plan.errors, warnings=plan.warnings)
    if not plan.requests:
        return result
    needed = needed_bytes([r.resolution for r in plan.requests], delivery)
    seconds = {}  # id(request) -> the model's time for it
    with OutputWriter(stage, out, delivery, needed) as output:  # each material's textures written as it is made
        for item in iter_job(plan.requests, options, pipelines, progress=progress, source=plan.source):
            if isinstance(item, RequestError):
                result.errors.append(item)
                continue
            output.add(item)
            seconds[id(item.request)] = item.seconds
        if seconds:
            order = [r for r in job_order(plan.requests) if id(r) in seconds]
            result.output = output.finish(order=order)
            result.lines = [f"{r.prim_path} -> {result.output.materials[r.prim_path]} ({seconds[id(r)]:.1f} s)"
                            for r in order]
    return result


def complete_maps(files: dict[str, Path], missing: list[str], tileable: bool = True, model: str = "default",
                  seed: int = 0, steps: int | None = None, device: str = "auto", pipelines: dict | None = None):
    """A material folder's missing maps generated around the maps it has, which are kept exactly:
    an edit whose source has placeholders for the missing maps. -> (maps, provenance)."""
    import tempfile

    import numpy as np

    width, height = image_size(next(iter(files.values())))
    placeholders = {"normal": photo.FLAT_NORMAL, "roughness": (photo.MID_ROUGHNESS,),
                    "specular": (photo.DIELECTRIC_SPECULAR,) * 3, "diffuse": (0.5, 0.5, 0.5)}
    with tempfile.TemporaryDirectory() as tmp:
        source = {name: str(path) for name, path in files.items()}
        for name in missing:
            pixels = np.broadcast_to(np.float32(placeholders[name]), (height, width, len(placeholders[name])))
            source[name] = str(write_image(Path(tmp) / f"{name}.png", pixels, fmt="png16"))
        request = MaterialRequest(edit_maps=tuple(missing), edit_source_maps=source, tileable=tileable, model=model,
                                  seed=seed, resolution=width, **({"steps": steps} if steps else {}))
        generated, errors = run_job([request], JobOptions(device=device), pipelines)
    if errors:
        raise errors[0]
    return generated[0].maps, {"model": generated[0].provenance["model"], "seed": seed, "steps": request.steps}
