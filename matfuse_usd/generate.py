"""The main job: every request of a scene through the model, into a materials layer beside it.

USD -> requests -> model -> maps -> USD; this module only wires the stages together.
`run_requests` is the one generation path: `generate`, `batch` and the pipeline hooks all call it.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import __version__
from .delivery import Delivery
from .errors import RequestError
from .request import DEFAULT_MAX_IMAGE_PIXELS, DEFAULT_MAX_RESOLUTION, MaterialRequest
from .usd.requests import read_requests
from .usd.scene import composition_warnings, open_scene
from .usd.writer import GeneratedMaterial, OutputPaths, needed_bytes, write_output

# MaterialRequest fields that name a file, and the attribute each came from (to name it in an error).
_FILE_ATTRIBUTES = {"sketch": "matfuse:sketch", "image": "matfuse:image", "photo": "matfuse:photo",
                    "edit_mask": "matfuse:edit:mask"}


@dataclass
class Overrides:
    """Command-line values; each wins over the prim's attribute when given."""
    model: str | None = None
    steps: int | None = None
    guidance: float | None = None
    seed: int | None = None
    sampler: str | None = None
    resolution: int | None = None
    extent: float | None = None

    def apply(self, request: MaterialRequest) -> MaterialRequest:
        changes = {"model": self.model, "steps": self.steps, "guidance_scale": self.guidance, "seed": self.seed,
                   "sampler": self.sampler, "resolution": self.resolution, "extent": self.extent}
        if request.is_edit:  # an edit keeps its source maps' size and density
            changes.update(resolution=None, extent=None)
        return dataclasses.replace(request, **{k: v for k, v in changes.items() if v is not None})


@dataclass
class GenerateResult:
    output: OutputPaths | None
    lines: list[str] = field(default_factory=list)  # one per generated request
    errors: list[RequestError] = field(default_factory=list)  # one per failed request
    warnings: list[str] = field(default_factory=list)  # composition problems, unknown attributes


def generate_scene(scene: str | Path, out_dir: str | Path, overrides: Overrides = Overrides(),
                   device: str = "auto", dtype: str = "fp32", max_resolution: int = DEFAULT_MAX_RESOLUTION,
                   progress: bool = True, pipelines: dict | None = None,
                   max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS, backend: str = "auto",
                   feature_cache: int = 0, delivery: Delivery = Delivery()) -> GenerateResult:
    """Raises SceneError (the scene cannot be opened) or OutputError (the output folder cannot take
    the run: refused before generating, or a write failed and the previous output stands)."""
    from .usd.output import check_output_dir, check_space
    stage = open_scene(scene)
    source = stage.GetRootLayer().realPath
    out = check_output_dir(out_dir, source)  # before any work: a bad --out costs nothing
    scan = read_requests(stage, max_resolution=max_resolution, max_image_pixels=max_image_pixels)
    result = GenerateResult(output=None, errors=list(scan.errors),
                            warnings=[*composition_warnings(stage), *map(str, scan.warnings)])
    requests = []
    for request in map(overrides.apply, scan.requests):
        try:
            request.validate(max_resolution)  # an overridden resolution still meets the cap
            requests.append(request)
        except RequestError as err:
            result.errors.append(err.at(file=source, prim=request.prim_path))
    if requests:
        check_space(out, needed_bytes([r.resolution for r in requests], delivery))
    generated, errors = run_requests(requests, pipelines, device=device, dtype=dtype, progress=progress,
                                     source=source, backend=backend, feature_cache=feature_cache)
    result.errors += errors
    if generated:
        result.output = write_output(stage, out, generated, delivery)
        result.lines = [f"{g.request.prim_path} -> {result.output.materials[g.request.prim_path]} "
                        f"({g.seconds:.1f} s)" for g in generated]
    return result


def run_requests(requests: list[MaterialRequest], pipelines: dict | None = None, *, device: str = "auto",
                 dtype: str = "fp32", progress: bool = False, source: str = "",
                 backend: str = "auto", feature_cache: int = 0) -> tuple[list[GeneratedMaterial], list[RequestError]]:
    """Generate every request with its model (each model loaded once into `pipelines`); a request that
    fails is one RequestError naming `source`, its prim and, where known, its attribute; the others
    go on. Returns (generated materials, errors)."""
    from .model.pipeline import MatFusePipeline  # torch only when generating

    pipelines = {} if pipelines is None else pipelines
    generated: list[GeneratedMaterial] = []
    errors: list[RequestError] = []
    for model_name in dict.fromkeys(r.model for r in requests):
        batch = [r for r in requests if r.model == model_name]
        try:
            if model_name not in pipelines:
                pipelines[model_name] = MatFusePipeline.from_pretrained(model_name, device=device, dtype=dtype,
                                                                        backend=backend, feature_cache=feature_cache)
            pipe = pipelines[model_name]
        except Exception as err:  # a missing or broken model fails its requests, not the others
            errors += [RequestError(_reason(err), file=source, prim=r.prim_path, attribute="matfuse:model")
                       for r in batch]
            continue
        for request, maps, seconds, error in _generate_batch(pipe, batch, progress):
            if error is not None:
                errors.append(_request_error(error, request, source))
            else:
                generated.append(GeneratedMaterial(request, maps, provenance(request, pipe.model_id,
                                                                                      **_speed(pipe)), seconds))
    return generated, errors


def complete_maps(files: dict[str, Path], missing: list[str], tileable: bool = True, model: str = "default",
                  seed: int = 0, steps: int | None = None, device: str = "auto", pipelines: dict | None = None):
    """A material folder's missing maps generated around the maps it has, which are kept exactly:
    an edit whose source has placeholders for the missing maps. -> (maps, provenance)."""
    import tempfile

    import numpy as np

    from .model import photo
    from .textures import image_size, write_image
    width, height = image_size(next(iter(files.values())))
    placeholders = {"normal": photo.FLAT_NORMAL, "roughness": (photo.MID_ROUGHNESS,),
                    "specular": (photo.DIELECTRIC_SPECULAR,) * 3, "diffuse": (0.5, 0.5, 0.5)}
    with tempfile.TemporaryDirectory() as tmp:
        source = {name: str(path) for name, path in files.items()}
        for name in missing:
            pixels = np.broadcast_to(np.float32(placeholders[name]), (height, width, len(placeholders[name])))
            source[name] = str(write_image(Path(tmp) / f"{name}.png", pixels, fmt="png16"))
        request = MaterialRequest(edit_maps=tuple(missing), edit_source_maps=source, tileable=tileable, model=model,
                                  seed=seed, **({"steps": steps} if steps else {}))
        generated, errors = run_requests([request], pipelines, device=device)
    if errors:
        raise errors[0]
    return generated[0].maps, {"model": generated[0].provenance["model"], "seed": seed, "steps": request.steps}


def provenance(request: MaterialRequest, model_id: str, **extra) -> dict:
    """What the Material's customData["matfuse"] records of how it was made."""
    size = {} if request.is_edit else {"resolution": request.resolution, "extent": request.extent}  # edits: the source's
    return {"requestHash": request.content_hash(), "model": model_id, "seed": request.seed, "steps": request.steps, **size,
            "sampler": request.sampler, "guidanceScale": request.guidance_scale, "packageVersion": __version__,
            "prim": request.prim_path, "prompt": request.prompt,
            **({"photo": Path(request.photo).name} if request.is_photo else {}), **extra}


def _speed(pipe) -> dict:
    """What provenance records of how the UNet ran."""
    speed = {"backend": pipe.unet_backend}
    if pipe.feature_cache > 1:
        speed["featureCache"] = pipe.feature_cache
    return speed


def _generate_batch(pipe, batch: list[MaterialRequest], progress: bool):
    """Yields (request, maps, seconds, error); a batch that fails is retried one request at a time."""
    start = time.perf_counter()
    try:
        maps = pipe(batch, progress=progress)
    except Exception:
        for request in batch:
            one = time.perf_counter()
            try:
                yield request, pipe(request, progress=progress), time.perf_counter() - one, None
            except Exception as err:
                yield request, None, 0.0, err
        return
    per_request = (time.perf_counter() - start) / max(len(batch), 1)
    for request, m in zip(batch, maps):
        yield request, m, per_request, None


def _request_error(err: Exception, request: MaterialRequest, source: str) -> RequestError:
    """The failure as one line; the attribute is the one whose file the error names, if any."""
    if isinstance(err, RequestError):
        return err.at(file=source, prim=request.prim_path)
    text = str(err)
    attribute = next((attr for name, attr in _FILE_ATTRIBUTES.items()
                      if getattr(request, name) and getattr(request, name) in text), "")
    if not attribute and any(path in text for path in request.edit_source_maps.values()):
        attribute = "matfuse:edit:source"
    return RequestError(_reason(err), file=source, prim=request.prim_path, attribute=attribute)


def _reason(err: Exception) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__
