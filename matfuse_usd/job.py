"""The one job path shared by `generate`, `batch` and the pipeline hooks: plan -> run -> publish.

    plan = plan_job(stage, options)      # requests read, options applied, each checked against the limits
    generated, errors = run_job(plan.requests, options, pipelines, source=plan.source)
    ... the caller writes `generated` to its target (an output folder, a layer), then
    warnings = picture_and_package(output, options)   # an output folder's thumbnail and usdz

USD -> requests -> model -> maps -> USD; this module only wires the stages together.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from .delivery.usdz import package_usdz
from .errors import ArgumentError, RequestError
from .options import JobOptions
from .preview.registration import record_no_thumbnail
from .request import MaterialRequest, read_inputs
from .usd.reader import read_requests
from .usd.scene import composition_warnings, require_stage
from .usd.writer import GeneratedMaterial, OutputPaths
from .version import __version__

# MaterialRequest fields that name a file, and the attribute each came from (to name it in an error).
_FILE_ATTRIBUTES = {"sketch": "matfuse:sketch", "image": "matfuse:image", "photo": "matfuse:photo",
                    "edit_mask": "matfuse:edit:mask"}


@dataclass
class Plan:
    source: str  # the scene's root layer file
    requests: list[MaterialRequest] = field(default_factory=list)  # valid, with the options applied
    errors: list[RequestError] = field(default_factory=list)  # one per request that cannot run
    warnings: list[str] = field(default_factory=list)  # composition problems, unknown attributes


def plan_job(stage, options: JobOptions) -> Plan:
    """Every request of the composed stage with `options` applied; a request that fails the limits,
    as authored or after the options, is one error naming the file, the prim and the attribute."""
    require_stage(stage, "plan_job")
    if not isinstance(options, JobOptions):
        raise ArgumentError(f"plan_job: `options` must be a JobOptions, not {type(options).__name__}")
    source = stage.GetRootLayer().realPath
    scan = read_requests(stage, max_resolution=options.max_resolution, max_image_pixels=options.max_image_pixels)
    plan = Plan(source, errors=list(scan.errors), warnings=[*composition_warnings(stage), *map(str, scan.warnings)])
    for request in map(options.apply, scan.requests):
        try:
            request.validate(options.max_resolution)
            plan.requests.append(request)
        except RequestError as err:
            plan.errors.append(err.at(file=source, prim=request.prim_path))
    return plan


def run_job(requests: list[MaterialRequest], options: JobOptions = JobOptions(), pipelines: dict | None = None, *,
            progress: bool = False, source: str = "") -> tuple[list[GeneratedMaterial], list[RequestError]]:
    """Every request through its model -> (generated materials, errors); see `iter_job`."""
    generated, errors = [], []
    for item in iter_job(requests, options, pipelines, progress=progress, source=source):
        (errors if isinstance(item, RequestError) else generated).append(item)
    return generated, errors


def iter_job(requests: list[MaterialRequest], options: JobOptions = JobOptions(), pipelines: dict | None = None, *,
             progress: bool = False, source: str = ""):
    """Generate every request with its model, yielding each GeneratedMaterial as its batch is done
    (a caller that writes and drops it holds one batch's maps at a time), or a RequestError naming
    `source`, its prim and, where known, its attribute; the others go on. `pipelines` is the pool,
    keyed by `options.pipeline_key(model)`: each model is loaded once per device, dtype and backend.
    Raises ArgumentError when the device cannot run here."""
    from .model.devices import device_problem  # torch only when generating

    problem = device_problem(options.device) if requests else None
    if problem:  # the whole job's, not one request's or its model's
        raise ArgumentError(f"device {options.device!r}: {problem}")
    pipelines = {} if pipelines is None else pipelines
    for model_name in dict.fromkeys(r.model for r in requests):
        batch = [r for r in requests if r.model == model_name]
        try:
            pipe = load_pipeline(model_name, options, pipelines, text=any(r.prompt for r in batch))
        except Exception as err:  # a missing or broken model fails its requests, not the others
            for r in batch:
                yield RequestError(_reason(err), file=source, prim=r.prim_path, attribute="matfuse:model")
            continue
        for request, maps, seconds, together, error in _generate_batches(pipe, batch, progress):
            if error is not None:
                yield _request_error(error, request, source)
            else:
                record = provenance(request, pipe.model_id, **_speed(pipe),
                                    **({"photoMaps": "estimated"} if pipe.estimates(request) else {}))
                yield GeneratedMaterial(request, maps, record, seconds, together)


def use_threads(options: JobOptions) -> None:
    """torch's thread count set to the job's, process-wide (its own and the ONNX Runtime sessions
    made from then on), before the model loads or `auto` picks a dtype: the dtype probe is kept
    per thread count, so a dtype settled at another count than the model runs with could differ."""
    if options.threads:
        import torch  # torch only when a job runs the model: planning a scene never loads it

        torch.set_num_threads(options.threads)


def load_pipeline(model_name: str, options: JobOptions, pipelines: dict, text: bool = True):
    """The pool's pipeline for `model_name` as `options` run it, loaded on first use, and warmed up
    (with its text tower when `text`: prompts will follow)."""
    from .model.pipeline import MatFusePipeline  # torch only when generating
    use_threads(options)
    key = options.pipeline_key(model_name)
    if key not in pipelines:
        pipelines[key] = MatFusePipeline.from_pretrained(model_name, device=options.device, dtype=options.dtype,
                                                         backend=options.backend, clip_dir=options.clip_dir,
                                                         feature_cache=options.feature_cache)
    return pipelines[key].warm_up(text)


def job_order(requests: list[MaterialRequest]) -> list[MaterialRequest]:
    """The order a job's materials are named and listed in: each model's requests (models in the
    order the scene first names them), in scene order."""
    return [r for model in dict.fromkeys(r.model for r in requests) for r in requests if r.model == model]


def provenance(request: MaterialRequest, model_id: str, **extra) -> dict:
    """What the Material's customData["matfuse"] records of how it was made."""
    size = {} if request.is_edit else {"resolution": request.resolution, "extent": request.extent}  # edits: the source's
    return {"requestHash": request.content_hash(), "model": model_id, "seed": request.seed, "steps": request.steps, **size,
            "sampler": request.sampler, "guidanceScale": request.guidance_scale, "packageVersion": __version__,
            "prim": request.prim_path, "prompt": request.prompt, "priors": request.priors,
            **({"promptReading": request.reading.summary()} if request.reading is not None and request.prompt else {}),
            **({"photo": Path(request.photo).name} if request.is_photo else {}), **extra}


def picture_and_package(output: OutputPaths, options: JobOptions) -> list[str]:
    """A written output folder's thumbnail (`output.thumbnail`) and then its usdz, which packages
    the thumbnail (in `output.extras`), as `options` ask -> warnings (why there is no thumbnail)."""
    warnings = []
    if options.thumbnail:
        output.thumbnail, skipped = thumbnail_for_output(output, options.thumbnail_size)
        warnings += [skipped] if skipped else []
    if options.delivery.usdz:
        output.extras.append(package_usdz(output.root_layer))
    return warnings


def thumbnail_for_output(output: OutputPaths, size: int) -> tuple[Path | None, str | None]:
    """The one thumbnail policy of an output folder: the composed output rendered and registered in
    its root layer -> (image, None). A scene with nothing to picture records why in the root layer
    (a rerun knows the output is complete without one) -> (None, the reason)."""
    # The renderer (trimesh, OpenGL) loads only when a picture is made.
    from .preview.thumbnail import ThumbnailError, thumbnail_for_output as render_and_register
    try:
        return render_and_register(output, size=size), None
    except ThumbnailError as err:  # the materials are what was asked for
        record_no_thumbnail(output.root_layer, str(err))
        return None, f"thumbnail skipped: {err}"


def _speed(pipe) -> dict:
    """What provenance records of how the UNet ran."""
    speed = {"backend": pipe.unet_backend}
    if pipe.precision != "fp32":
        speed["dtype"] = pipe.precision
    if pipe.feature_cache > 1:
        speed["featureCache"] = pipe.feature_cache
    return speed


def _generate_batches(pipe, requests: list[MaterialRequest], progress: bool):
    """Yields (request, maps, seconds, batch size, error), one UNet batch at a time; a batch that
    fails is retried one request at a time. `seconds`: the wall time of the call that made the
    request, with the others of its batch. Each batch's files are read as it starts: the job holds
    one batch's pictures at a time."""
    for indices in pipe.batches(requests):
        batch, inputs = [], []
        for request in (requests[i] for i in indices):
            try:
                inputs.append(read_inputs(request))
                batch.append(request)
            except Exception as err:  # an unreadable file fails its request
                yield request, None, 0.0, 1, err
        if not batch:
            continue
        start = time.perf_counter()
        try:
            maps = pipe(batch, inputs, progress=progress)
        except Exception:
            for request, given in zip(batch, inputs):
                one = time.perf_counter()
                try:
                    yield request, pipe(request, given, progress=progress), time.perf_counter() - one, 1, None
                except Exception as err:
                    yield request, None, 0.0, 1, err
            continue
        seconds = time.perf_counter() - start
        for request, m in zip(batch, maps):
            yield request, m, seconds, len(batch), None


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
