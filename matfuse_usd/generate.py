"""`matfuse-usd generate`: every request of one scene into an output folder beside it (never the
source), with its deliveries and its thumbnail."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import RequestError
from .job import JobOptions, iter_job, job_order, picture_and_package, plan_job, run_job
from .model import photo
from .request import MaterialRequest
from .textures import TextureError, image_size, read_image, write_image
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
                   on_made: Callable[[str, int, int], None] | None = None) -> GenerateResult:
    """The scene's materials, written as `options.delivery` asks, then the output's thumbnail and
    usdz (`result.output.thumbnail`, `.extras`). Raises SceneError (the scene cannot be opened) or
    OutputError (the output folder cannot take the run: refused before generating, or a write
    failed and the previous output stands).
    `on_made(line, done, count)` is called as each request's textures are written, with a line
    that names its prim and its time, and how many of the `count` requests are done, failed ones
    included (the CLI prints it as progress)."""
    stage = open_scene(scene)
    out = check_output_dir(out_dir, stage.GetRootLayer().realPath)  # before any work: a bad --out costs nothing
    plan = plan_job(stage, options)
    result = GenerateResult(output=None, errors=plan.errors, warnings=plan.warnings)
    if not plan.requests:
        return result
    needed = needed_bytes([r.resolution for r in plan.requests], options.delivery)
    timing = {}  # id(request) -> how long the model took for it
    with OutputWriter(stage, out, options.delivery, needed) as output:  # each material's textures written as it is made
        for done, item in enumerate(iter_job(plan.requests, options, pipelines, progress=progress,
                                             source=plan.source), 1):
            if isinstance(item, RequestError):
                result.errors.append(item)
                continue
            output.add(item)
            timing[id(item.request)] = item.timing()
            if on_made:
                on_made(f"{item.request.prim_path} ({timing[id(item.request)]})", done, len(plan.requests))
        if timing:
            order = [r for r in job_order(plan.requests) if id(r) in timing]
            result.output = output.finish(order=order)
            result.lines = [f"{r.prim_path} -> {result.output.materials[r.prim_path]} ({timing[id(r)]})"
                            for r in order]
    if result.output:
        result.warnings += picture_and_package(result.output, options)
    return result


def complete_maps(files: dict[str, Path], missing: list[str], tileable: bool = True, model: str = "default",
                  seed: int = 0, steps: int | None = None, device: str = "auto", pipelines: dict | None = None):
    """A material folder's missing maps made around the maps it has, which are kept exactly -> (maps,
    provenance). With a colour map and the package's map estimator, the missing maps are read from
    the colour map (model/estimator.py); otherwise they are generated: an edit whose source has
    placeholders for the missing maps."""
    from .model.estimator import shipped_estimator  # torch only when a map is made
    estimator = shipped_estimator() if "diffuse" in files else None
    if estimator is not None:
        return _estimated_maps(estimator, files, missing, tileable)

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


def _estimated_maps(estimator, files: dict[str, Path], missing: list[str], tileable: bool):
    """The missing maps read from the colour map by `estimator`; the given maps as read_maps reads them."""
    from .model.estimator import estimate  # torch only when a map is made

    given = {name: read_image(path)[..., :3] for name, path in files.items()}  # alpha dropped
    estimated = photo.material_of(given["diffuse"], estimate(estimator, given["diffuse"], tileable), None)
    try:
        maps = estimated.replace(**given)
    except ValueError as err:
        raise TextureError(f"{Path(files['diffuse']).parent}: {err}") from None
    return maps, {"estimator": "shipped"}
