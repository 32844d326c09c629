"""The API that pipeline hooks call (Pyblish plug-ins, DCC callbacks, publish scripts).

    problems = validate(stage)                       # [] when the stage is fit to publish
    result = process(stage, layer, JobOptions())     # materials, bindings, thumbnail -> `layer` only

`process` computes everything with the Usd API first (requests, maps, an authored layer in
memory), then writes into the layer it is given with Sdf inside one `Sdf.ChangeBlock`, then
registers the thumbnail in it (`thumbnail_into_layer`). It never changes the stage's edit target
and never touches any other layer: the host (e.g. the active layer of a Houdini Solaris Python
LOP) decides where opinions go.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Usd

from .checks import has_control_character
from .delivery.mtlx import write_document
from .errors import ArgumentError, RequestError, printable
from .job import JobOptions, iter_job, job_order, plan_job
from .preview.registration import register_thumbnail_in
from .textures import temp_path, write_image
from .usd.output import check_space, thumbnail_name
from .usd.output_folder import TextureStaging
from .usd.reader import read_requests
from .usd.scene import require_stage
from .usd.writer import author_layer, materials_document, needed_bytes


@dataclass
class ProcessResult:
    materials: dict[str, str] = field(default_factory=dict)  # request prim -> material path
    textures: list[Path] = field(default_factory=list)
    thumbnail: Path | None = None
    mtlx: Path | None = None  # the MaterialX document, with `delivery.mtlx` and a saved target layer
    errors: list[RequestError] = field(default_factory=list)  # str() of each is one line
    warnings: list[str] = field(default_factory=list)  # composition problems, unknown attributes, no thumbnail


def validate(stage: Usd.Stage) -> list[str]:
    """One line per problem: invalid requests (missing files, bad values) and missing edit sources."""
    return [str(e) for e in problems(stage)]


def problems(stage: Usd.Stage) -> list[RequestError]:
    """`validate`'s problems as errors: each names its prim (`.prim`) and attribute (`.attribute`)."""
    require_stage(stage, "validate")
    scan = read_requests(stage)
    found = list(scan.errors)
    for request in scan.requests:
        for name, path in request.edit_source_maps.items():
            if not Path(path).is_file():
                found.append(RequestError(f"{name} texture missing: {path}", prim=request.prim_path,
                                          attribute="matfuse:edit:source"))
    return found


def process(stage: Usd.Stage, layer: Sdf.Layer, options: JobOptions | None = None, pipelines: dict | None = None,
            prims: Iterable[str] | None = None, texture_dir: str | os.PathLike | None = None,
            progress: bool = False) -> ProcessResult:
    """The materials of the stage's requests (of the request prims `prims` names, when given: a
    publish's selected instances) into `layer`, their textures into `texture_dir` (default:
    textures/ beside the layer's file). Raises OutputError when the texture folder's filesystem
    lacks the room (before generating)."""

    require_stage(stage, "process")
    if not isinstance(layer, Sdf.Layer):
        raise ArgumentError(f"process: `layer` must be an Sdf.Layer, not {type(layer).__name__}")
    options = options or JobOptions()
    if not isinstance(options, JobOptions):
        raise ArgumentError(f"process: `options` must be a JobOptions, not {type(options).__name__}")
    if options.delivery.gltf or options.delivery.gltf_materials_only or options.delivery.usdz:
        raise ArgumentError("process: the hooks write into a layer, not an output folder: glTF and usdz come "
                            "from `matfuse-usd generate` or `batch`")
    if texture_dir is not None and not isinstance(texture_dir, (str, os.PathLike)):
        raise ArgumentError(f"process: `texture_dir` must be a folder's path, not {type(texture_dir).__name__}")
    if texture_dir is not None and has_control_character(os.fspath(texture_dir)):
        raise ArgumentError(f"process: `texture_dir` {printable(os.fspath(texture_dir))}: a control character (a "
                            "newline, a tab) in the path: USD cannot write an asset path holding one")
    texture_dir, prefix = _texture_location(layer, texture_dir)
    plan = plan_job(stage, options)
    if prims is not None:
        chosen = {str(p) for p in prims}
        plan.requests = [r for r in plan.requests if r.prim_path in chosen]
        plan.errors = [e for e in plan.errors if e.prim in chosen]
    result = ProcessResult(errors=plan.errors, warnings=plan.warnings)
    if plan.requests:
        check_space(_existing_parent(texture_dir), needed_bytes([r.resolution for r in plan.requests], options.delivery))
    with TextureStaging(texture_dir, options.delivery) as staging:  # textures written as each batch is made
        for item in iter_job(plan.requests, options, pipelines, progress=progress, source=plan.source):
            if isinstance(item, RequestError):
                result.errors.append(item)
            else:
                staging.add(item)
        if not staging.added:
            return result
        placed = staging.place(stage, job_order(plan.requests))
    authored, result.textures, result.materials = author_layer(stage, placed, prefix, options.delivery)
    with Sdf.ChangeBlock():
        merge_layer(authored, layer)
    if options.thumbnail:
        # beside the layer's file, as the CLI and the Pyblish integrator put it; an anonymous layer's with its textures
        folder, where = (None, ".") if layer.realPath else (texture_dir, prefix)
        result.thumbnail, skipped = thumbnail_into_layer(stage, layer, options.thumbnail_size, folder, where)
        result.warnings += [skipped] if skipped else []
    if options.delivery.mtlx and layer.realPath:  # beside the layer, where its texture paths resolve
        result.mtlx = write_document(materials_document(authored), Path(layer.realPath).with_suffix(".mtlx"))
    return result


def _existing_parent(folder: Path) -> Path:
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def _texture_location(layer: Sdf.Layer, texture_dir: str | os.PathLike | None) -> tuple[Path, str]:
    if texture_dir:
        folder = Path(texture_dir).resolve()
        if layer.realPath:
            rel = os.path.relpath(folder, Path(layer.realPath).parent)
            return folder, f"./{Path(rel).as_posix()}"
        return folder, folder.as_posix()
    if not layer.realPath:
        raise ArgumentError("process: an anonymous target layer needs `texture_dir`")
    return Path(layer.realPath).parent / "textures", "./textures"


def thumbnail_into_layer(stage: Usd.Stage, layer: Sdf.Layer, size: int = 256, folder: Path | None = None,
                         prefix: str = ".") -> tuple[Path | None, str | None]:
    """The one thumbnail policy of a layer target: `stage` rendered as it composes with `layer`'s
    opinions on top, the picture written into `folder` (default: beside the layer) as
    <layer stem>_thumbnail.png and registered (AssetPreviewsAPI, on the stage's default prim) in
    `layer` only -> (image, None); a stage with nothing to picture -> (None, the reason).

    The layer's opinions are saved for a moment beside its file, so that relative texture paths
    resolve as they will there."""
    from .preview.thumbnail import ThumbnailError, render_stage  # the renderer only when picturing

    if folder is None and not layer.realPath:
        raise ArgumentError("thumbnail_into_layer: an anonymous layer needs `folder`")
    folder = Path(folder) if folder is not None else Path(layer.realPath).parent
    beside = Path(layer.realPath).parent if layer.realPath else folder
    tmp = temp_path(beside / "matfuse-preview.usda")
    try:
        layer.Export(str(tmp))
        preview = Sdf.Layer.CreateAnonymous(".usda")
        preview.subLayerPaths = [str(tmp), stage.GetRootLayer().identifier]
        frame = render_stage(Usd.Stage.Open(preview), size)
    except ThumbnailError as err:
        return None, f"thumbnail skipped: {err}"
    finally:
        tmp.unlink(missing_ok=True)
    name = thumbnail_name(Path(layer.realPath).stem) if layer.realPath else "thumbnail.png"  # one per layer
    image = write_image(folder / name, frame.image)
    if stage.GetDefaultPrim():
        register_thumbnail_in(layer, stage.GetDefaultPrim().GetPath(), f"{prefix}/{name}")
    return image, None


def merge_layer(source: Sdf.Layer, target: Sdf.Layer) -> None:
    """Copy every prim and property opinion of `source` into `target`, keeping what `target` already
    says elsewhere (a plain CopySpec of a prim would replace its whole subtree)."""
    def visit(path: Sdf.Path):
        if not path.IsPrimPath():
            return
        src = source.GetPrimAtPath(path)
        dst = target.GetPrimAtPath(path)
        if dst is None:
            dst = Sdf.CreatePrimInLayer(target, path)
            dst.specifier = src.specifier
            if src.typeName:
                dst.typeName = src.typeName
        elif src.specifier == Sdf.SpecifierDef and dst.specifier == Sdf.SpecifierOver:
            dst.specifier = Sdf.SpecifierDef
            dst.typeName = src.typeName or dst.typeName
        for key in ("customData", "kind"):
            if src.HasInfo(key):
                dst.SetInfo(key, src.GetInfo(key))
        if src.HasInfo("apiSchemas"):
            old = dst.GetInfo("apiSchemas") if dst.HasInfo("apiSchemas") else None
            items = list(old.prependedItems) if old else []
            items += [i for i in src.GetInfo("apiSchemas").GetAddedOrExplicitItems() if i not in items]
            dst.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=items))
        for prop in src.properties:
            Sdf.CopySpec(source, prop.path, target, prop.path)
    source.Traverse(Sdf.Path.absoluteRootPath, visit)
