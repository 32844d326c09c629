"""The API that pipeline hooks call (Pyblish plug-ins, DCC callbacks, publish scripts).

    problems = validate(stage)                       # [] when the stage is fit to publish
    result = process(stage, layer, ProcessOptions())  # materials, bindings, thumbnail -> `layer` only

`process` computes everything with the Usd API first (requests, maps, an authored layer in
memory), then writes into the layer it is given with Sdf inside one `Sdf.ChangeBlock`. It never
changes the stage's edit target and never touches any other layer: the host (e.g. the active
layer of a Houdini Solaris Python LOP) decides where opinions go.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Usd

from .delivery import Delivery
from .errors import ArgumentError, RequestError, require_stage
from .usd.requests import read_requests
from .usd.writer import author_materials


@dataclass
class ProcessOptions:
    model: str | None = None  # wins over matfuse:model when given
    steps: int | None = None
    guidance: float | None = None
    sampler: str | None = None  # ddim, dpmpp-2m or unipc
    resolution: int | None = None  # map size in pixels (not for edits)
    extent: float | None = None  # surface covered, in model tiles (not for edits)
    device: str = "auto"
    backend: str = "auto"  # where the UNet runs: auto, eager or onnx
    feature_cache: int = 0  # N > 1: the whole UNet every N-th step (faster, slightly different)
    texture_dir: str | None = None  # default: textures/ beside the target layer's file
    delivery: Delivery | dict = field(default_factory=Delivery)  # texture files, the MaterialX network (a dict
    # of Delivery fields is taken too, as pipeline settings come: {"workflow": "metallic", "mtlx": True})

    def __post_init__(self):
        if isinstance(self.delivery, dict):
            self.delivery = Delivery(**self.delivery)
        if self.delivery.gltf or self.delivery.gltf_materials_only:
            raise ValueError("the hooks write into a layer, not an output folder: glTF comes from "
                             "`matfuse-usd generate --gltf` or `batch --gltf`")
    thumbnail: bool = True
    thumbnail_size: int = 256
    progress: bool = False


@dataclass
class ProcessResult:
    materials: dict[str, str] = field(default_factory=dict)  # request prim -> material path
    textures: list[Path] = field(default_factory=list)
    thumbnail: Path | None = None
    mtlx: Path | None = None  # the MaterialX document, with `delivery.mtlx` and a saved target layer
    errors: list[RequestError] = field(default_factory=list)  # str() of each is one line


def validate(stage: Usd.Stage) -> list[str]:
    """One line per problem: invalid requests (missing files, bad values) and missing edit sources."""
    require_stage(stage, "validate")
    scan = read_requests(stage)
    problems = [str(e) for e in scan.errors]
    for request in scan.requests:
        for name, path in request.edit_source_maps.items():
            if not Path(path).is_file():
                problems.append(str(RequestError(f"{name} texture missing: {path}", prim=request.prim_path,
                                                 attribute="matfuse:edit:source")))
    return problems


def process(stage: Usd.Stage, layer: Sdf.Layer, options: ProcessOptions | None = None,
            pipelines: dict | None = None) -> ProcessResult:
    from .generate import Overrides, run_requests  # heavy imports (torch) only when processing

    require_stage(stage, "process")
    if not isinstance(layer, Sdf.Layer):
        raise ArgumentError(f"process: `layer` must be an Sdf.Layer, not {type(layer).__name__}")
    options = options or ProcessOptions()
    result = ProcessResult()
    scan = read_requests(stage)
    result.errors += scan.errors
    overrides = Overrides(options.model, options.steps, options.guidance, sampler=options.sampler,
                          resolution=options.resolution, extent=options.extent)
    requests = [overrides.apply(r) for r in scan.requests]
    generated, errors = run_requests(requests, pipelines, device=options.device, backend=options.backend,
                                     feature_cache=options.feature_cache, progress=options.progress,
                                     source=stage.GetRootLayer().realPath)
    result.errors += errors
    if not generated:
        return result

    texture_dir, prefix = _texture_location(layer, options)
    authored, result.textures, result.materials = author_materials(stage, generated, texture_dir, prefix,
                                                                   options.delivery)
    thumbnail_asset = None
    if options.thumbnail:
        result.thumbnail, thumbnail_asset = _thumbnail(stage, authored, layer, texture_dir, prefix, options)
    with Sdf.ChangeBlock():
        merge_layer(authored, layer)
        if thumbnail_asset:
            register_thumbnail_in_layer(layer, stage, thumbnail_asset)
    if options.delivery.mtlx and layer.realPath:  # beside the layer, where its texture paths resolve
        from .delivery.mtlx import write_document
        from .usd.writer import materials_document
        result.mtlx = write_document(materials_document(authored), Path(layer.realPath).with_suffix(".mtlx"))
    return result


def _texture_location(layer: Sdf.Layer, options: ProcessOptions) -> tuple[Path, str]:
    if options.texture_dir:
        folder = Path(options.texture_dir).resolve()
        if layer.realPath:
            rel = os.path.relpath(folder, Path(layer.realPath).parent)
            return folder, f"./{Path(rel).as_posix()}"
        return folder, folder.as_posix()
    if not layer.realPath:
        raise ValueError("an anonymous target layer needs ProcessOptions.texture_dir")
    return Path(layer.realPath).parent / "textures", "./textures"


def _thumbnail(stage, authored, layer, texture_dir, prefix, options):
    """Render the stage as it will compose. The new opinions are saved for a moment beside the target
    layer, so their relative texture paths resolve as they will there."""
    from .preview.thumbnail import render_stage
    from .textures import write_image
    folder = Path(layer.realPath).parent if layer.realPath else texture_dir
    from .textures import temp_path
    tmp = temp_path(folder / "matfuse-preview.usda")
    try:
        authored.Export(str(tmp))
        preview = Sdf.Layer.CreateAnonymous(".usda")
        preview.subLayerPaths = [str(tmp), stage.GetRootLayer().identifier]
        frame = render_stage(Usd.Stage.Open(preview), options.thumbnail_size)
    finally:
        tmp.unlink(missing_ok=True)
    from .usd.output import thumbnail_name
    name = thumbnail_name(Path(layer.realPath).stem) if layer.realPath else "thumbnail.png"  # one per layer
    image = write_image(texture_dir / name, frame.image)
    return image, f"{prefix}/{name}"


def register_thumbnail_in_layer(layer: Sdf.Layer, stage: Usd.Stage, asset: str) -> None:
    """AssetPreviewsAPI default thumbnail on the stage's default prim, authored in `layer` only."""
    prim = stage.GetDefaultPrim()
    if not prim:
        return
    spec = Sdf.CreatePrimInLayer(layer, prim.GetPath())
    schemas = spec.GetInfo("apiSchemas")
    items = list(schemas.prependedItems) if schemas else []
    if "AssetPreviewsAPI" not in items:
        spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=items + ["AssetPreviewsAPI"]))
    info = dict(spec.assetInfo) if spec.assetInfo else {}
    info["previews"] = {"thumbnails": {"default": {"defaultImage": Sdf.AssetPath(asset)}}}
    spec.assetInfo = info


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
