"""Authors generated maps as bound UsdPreviewSurface materials in an output layer.

The output is a folder that never touches the source scene:

    OUT/<stem>.usda            root layer: the source's upAxis, metersPerUnit, defaultPrim;
                               sublayers ./<stem>.materials.usda over the source scene
    OUT/<stem>.materials.<hash>.usda  materials, shader networks, bindings (`over`s on source prims)
    OUT/textures/              one file per map, <Material>_<map>.<hash>.png

Textures are `./`-relative to the materials layer, so they move with the folder; the source
scene is referred to by its absolute path, so the folder can be moved anywhere (a publish
area, a review share) while the library scene stays where it is. Textures and the materials
layer are content-named (`Floor_diffuse.1a2b3c4d.png`) and verified before the root layer is
replaced, the run's one switch (see `output.py`): an interrupted run leaves the previous output.
Writing a whole output folder (textures as each material is made, then the layers) is
`output_folder.py`'s; this module authors.
"""

from __future__ import annotations

import errno
import hashlib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from ..delivery import Delivery
from ..delivery.mtlx import document, network
from ..errors import RequestError
from ..maps import MaterialMaps
from ..request import MaterialRequest
from ..textures import estimated_bytes, fault_point, file_digest, sync_dir, sync_file, temp_path
from ..version import __version__
from .output import TEXTURE_DIR


# texture name: (UsdPreviewSurface input, its type, UsdUVTexture output, its type, sourceColorSpace)
_TEXTURE_WIRING = {
    "diffuse": ("diffuseColor", Sdf.ValueTypeNames.Color3f, "rgb", Sdf.ValueTypeNames.Float3, "sRGB"),
    "basecolor": ("diffuseColor", Sdf.ValueTypeNames.Color3f, "rgb", Sdf.ValueTypeNames.Float3, "sRGB"),
    "normal": ("normal", Sdf.ValueTypeNames.Normal3f, "rgb", Sdf.ValueTypeNames.Float3, "raw"),
    "roughness": ("roughness", Sdf.ValueTypeNames.Float, "r", Sdf.ValueTypeNames.Float, "raw"),
    "specular": ("specularColor", Sdf.ValueTypeNames.Color3f, "rgb", Sdf.ValueTypeNames.Float3, "sRGB"),
    "metallic": ("metallic", Sdf.ValueTypeNames.Float, "r", Sdf.ValueTypeNames.Float, "raw"),
}
_WORKFLOW_TEXTURES = {"specular": ("diffuse", "normal", "roughness", "specular"),
                      "metallic": ("basecolor", "normal", "roughness", "metallic")}
# [0, 1] texels to tangent-space [-1, 1]; DirectX files (green down) have their y turned back up.
_NORMAL_SCALE_BIAS = {"opengl": ((2.0, 2.0, 2.0, 1.0), (-1.0, -1.0, -1.0, 0.0)),
                      "directx": ((2.0, -2.0, 2.0, 1.0), (-1.0, 1.0, -1.0, 0.0))}
# MaterialX types -> USD value types, for the mtlx network's inputs.
_MTLX_TYPES = {"filename": Sdf.ValueTypeNames.Asset, "string": Sdf.ValueTypeNames.String,
               "float": Sdf.ValueTypeNames.Float, "vector2": Sdf.ValueTypeNames.Float2,
               "vector3": Sdf.ValueTypeNames.Vector3f, "color3": Sdf.ValueTypeNames.Color3f,
               "surfaceshader": Sdf.ValueTypeNames.Token}
_DELIVERY_KEY = "matfuseDelivery"  # customData: how a Material's textures were written (`delivery_record`)
_SHADER_PREFIX = "MatFuse"  # our shaders' names, so filling an existing Material never collides
MAX_STEM = 48  # texture file stems longer than this are cut and given a hash (file names stay short)


@dataclass
class GeneratedMaterial:
    """Maps for one request, with what produced them (stored in the Material's customData)."""
    request: MaterialRequest
    maps: MaterialMaps | None  # None once its textures are written (usd/output_folder.py)
    provenance: dict = field(default_factory=dict)
    seconds: float = 0.0  # wall time of the model call that made it
    batch: int = 1  # how many requests that call made together (`seconds` is the whole call's)

    def timing(self) -> str:
        """How long it took, as the CLI prints it: "1.2 s", or "4.8 s, a batch of 4"."""
        return f"{self.seconds:.1f} s" + (f", a batch of {self.batch}" if self.batch > 1 else "")


@dataclass
class OutputPaths:
    root_layer: Path
    materials_layer: Path
    textures: list[Path]
    materials: dict[str, str]  # request prim path -> material prim path
    extras: list[Path] = field(default_factory=list)  # the deliveries beside the USD: .mtlx, .glb, .usdz
    thumbnail: Path | None = None  # registered on the root layer's default prim


def output_paths(source: str | os.PathLike, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """The root layer, and the materials layer's name before its content hash is added."""
    stem = Path(source).stem
    out_dir = Path(out_dir).resolve()
    return out_dir / f"{stem}.usda", out_dir / f"{stem}.materials.usda"


def needed_bytes(resolutions, delivery: Delivery = Delivery()) -> int:
    """An upper bound on what a run with materials of these resolutions writes (the four maps'
    bound for each two texture files a delivery adds, and as much again for a glTF)."""
    files = len(delivery.texture_names) * (2 if delivery.gltf or delivery.gltf_materials_only else 1)
    sizes = [delivery.texture_size or r for r in resolutions]
    return sum(estimated_bytes(r, delivery.texture_format) * files // 4 for r in sizes) + (1 << 20)


def delivery_record(layer: Sdf.Layer, material_path: str) -> dict:
    """How a generated Material's textures were written (customData): its `name` (texture stem,
    unique in the output), `textures` (name -> asset path), `tileable`, `normalConvention`, `mtlx`."""
    spec = layer.GetPrimAtPath(material_path)
    return {k: (dict(v) if hasattr(v, "keys") else v)
            for k, v in dict(spec.customData.get(_DELIVERY_KEY, {}) if spec else {}).items()}


def materials_document(materials_layer: Sdf.Layer):
    """The MaterialX document of every mtlx network in a materials layer, file paths as the layer
    names them (relative to its folder)."""
    networks = {}

    def visit(path):
        record = delivery_record(materials_layer, path) if path.IsPrimPath() else {}
        if record.get("mtlx"):
            files = {name: file.removeprefix("./") for name, file in record["textures"].items()}
            networks[record["name"]] = network(files, bool(record["tileable"]), record["normalConvention"])
    materials_layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return document(dict(sorted(networks.items())))


@dataclass
class PlacedMaterial:
    """A generated material whose textures are on disk, with its place in the output."""
    request: MaterialRequest
    provenance: dict
    path: Sdf.Path  # the Material prim
    stem: str  # its texture files' stem, unique in the output
    files: dict[str, Path]  # texture name -> file


def author_layer(stage: Usd.Stage, placed: list[PlacedMaterial], texture_prefix: str,
                 delivery: Delivery = Delivery()) -> tuple[Sdf.Layer, list[Path], dict[str, str]]:
    """An anonymous layer holding the materials and bindings (`over`s) for `stage`, from textures
    already on disk -> (layer, texture files, {request prim: material path})."""
    materials_layer = Sdf.Layer.CreateAnonymous(".usda")
    authoring = Usd.Stage.Open(root_layer([materials_layer.identifier, stage.GetRootLayer().identifier], stage))
    authoring.SetEditTarget(authoring.GetEditTargetForLocalLayer(materials_layer))
    looks = MaterialNames(stage).looks
    if not authoring.GetPrimAtPath(looks) and any(p.request.target == "geometry" for p in placed):
        UsdGeom.Scope.Define(authoring, looks)
    textures, materials = [], {}
    for item in placed:
        req = item.request
        textures.extend(item.files.values())
        material = _author_material(authoring, item.path, item.files, req.tileable, texture_prefix, delivery,
                                    item.stem)
        material.GetPrim().SetCustomDataByKey("matfuse", {"version": __version__, **item.provenance,
                                                          **delivery.provenance()})
        if req.target == "geometry":
            _bind(authoring, req.prim_path, material)
        materials[req.prim_path] = str(item.path)
    prefix = texture_prefix.rstrip("/")
    materials_layer.customLayerData = {"matfuse": {"version": __version__, "role": "materials",
                                                   "textures": Vt.StringArray([f"{prefix}/{f.name}" for f in textures])}}
    return materials_layer, textures, materials


def root_layer(sublayers: list[str], source_stage: Usd.Stage, extra: dict | None = None) -> Sdf.Layer:
    """An anonymous layer with the source's stage metadata and the given sublayers."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths = sublayers
    source_root = source_stage.GetRootLayer()
    if source_root.defaultPrim:
        layer.defaultPrim = source_root.defaultPrim
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.GetStageUpAxis(source_stage))
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, UsdGeom.GetStageMetersPerUnit(source_stage))
    layer.customLayerData = {"matfuse": {"version": __version__, "source": source_root.realPath, **(extra or {})}}
    return layer


def _author_material(stage: Usd.Stage, path: Sdf.Path, files: dict[str, Path], tileable: bool,
                     texture_prefix: str = f"./{TEXTURE_DIR}", delivery: Delivery = Delivery(),
                     name: str = "") -> UsdShade.Material:
    """`name`: the material's texture stem, unique in the output (names its MaterialX nodes)."""
    material = UsdShade.Material.Define(stage, path)

    # One UsdPreviewSurface: the specular workflow, as MatFuse's maps describe it, or metallic.
    surface = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}Surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(int(delivery.workflow == "specular"))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")

    # Texture coordinates from the mesh's `st` primvar.
    st_reader = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}TexCoords"))
    st_reader.CreateIdAttr("UsdPrimvarReader_float2")
    st_reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_output = st_reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    wrap = "repeat" if tileable else "clamp"
    for texture_name in _WORKFLOW_TEXTURES[delivery.workflow]:
        surface_input, input_type, channel, channel_type, colour_space = _TEXTURE_WIRING[texture_name]
        texture = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}{texture_name.title()}"))
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"{texture_prefix}/{files[texture_name].name}")
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_output)
        texture.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        texture.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colour_space)
        if texture_name == "normal":
            scale, bias = _NORMAL_SCALE_BIAS[delivery.normal_convention]
            texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(scale)
            texture.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(bias)
        output = texture.CreateOutput(channel, channel_type)
        surface.CreateInput(surface_input, input_type).ConnectToSource(output)
    assets = {texture: f"{texture_prefix}/{f.name}" for texture, f in files.items()}
    if delivery.mtlx:
        _author_mtlx(stage, material, assets, tileable, delivery.normal_convention)
    material.GetPrim().SetCustomDataByKey(_DELIVERY_KEY, {
        "name": name or _identifier(path.name), "textures": assets, "tileable": tileable,
        "normalConvention": delivery.normal_convention, "mtlx": delivery.mtlx})
    return material


def _author_mtlx(stage: Usd.Stage, material: UsdShade.Material, files: dict[str, str], tileable: bool,
                 normal_convention: str) -> None:
    """The MaterialX OpenPBR network in the `mtlx` render context, beside the UsdPreviewSurface
    (which stays the universal `outputs:surface`); the `.mtlx` document is rebuilt from the
    Material's delivery record (`delivery_record`)."""
    nodes = network(files, tileable, normal_convention)
    shaders = {}
    for node in nodes:
        shader = UsdShade.Shader.Define(stage, material.GetPath().AppendChild(f"{_SHADER_PREFIX}Mtlx_{node.name}"))
        shader.CreateIdAttr(node.nodedef)
        for name, (kind, value) in node.values.items():
            attr = shader.CreateInput(name, _MTLX_TYPES[kind])
            attr.Set(Sdf.AssetPath(value) if kind == "filename" else value)
            if name == "file":
                attr.GetAttr().SetColorSpace(node.colorspace or "raw")
        for name, (kind, upstream) in node.links.items():
            shader.CreateInput(name, _MTLX_TYPES[kind]).ConnectToSource(shaders[upstream].ConnectableAPI(), "out")
        shader.CreateOutput("out", _MTLX_TYPES[node.type])
        shaders[node.name] = shader
    material.CreateSurfaceOutput("mtlx").ConnectToSource(shaders[nodes[-1].name].ConnectableAPI(), "out")


def _bind(stage: Usd.Stage, prim_path: str, material: UsdShade.Material) -> None:
    prim = stage.GetPrimAtPath(prim_path)
    if prim.IsInstanceProxy():
        raise RequestError("cannot bind inside an instance: put the request on the instance's root "
                           "prim or make that prim non-instanceable", prim=prim_path)
    if prim.IsA(UsdGeom.Subset):
        _join_material_bind_family(UsdGeom.Subset(prim))
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def _join_material_bind_family(subset: UsdGeom.Subset) -> None:
    """Only subsets of the `materialBind` family take bindings; a family of faces that do not
    overlap is declared `nonOverlapping`, as USD's validators ask."""
    if subset.GetFamilyNameAttr().Get() == UsdShade.Tokens.materialBind:
        return
    subset.GetFamilyNameAttr().Set(UsdShade.Tokens.materialBind)
    geom = UsdGeom.Imageable(subset.GetPrim().GetParent())
    binding = UsdShade.MaterialBindingAPI(geom.GetPrim())
    if binding.GetMaterialBindSubsetsFamilyType() == UsdGeom.Tokens.unrestricted:
        element = subset.GetElementTypeAttr().Get()
        valid, _ = UsdGeom.Subset.ValidateFamily(geom, element, UsdShade.Tokens.materialBind)
        if valid:
            binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.nonOverlapping)


class MaterialNames:
    """Deterministic, collision-free material paths and texture stems."""

    def __init__(self, stage: Usd.Stage):
        default = stage.GetDefaultPrim()
        self.looks = (default.GetPath() if default else Sdf.Path.absoluteRootPath).AppendChild("Looks")
        self.stage = stage
        self.used_paths: set[Sdf.Path] = set()
        self.used_stems: set[str] = set()

    def material_path(self, request: MaterialRequest) -> Sdf.Path:
        prim_path = Sdf.Path(request.prim_path)
        if request.target == "material":
            return prim_path
        name = _identifier(prim_path.name)
        path = self.looks.AppendChild(name)
        index = 1
        while path in self.used_paths or self._taken_by_source(path):
            path = self.looks.AppendChild(f"{name}_{index}")
            index += 1
        self.used_paths.add(path)
        return path

    def _taken_by_source(self, path: Sdf.Path) -> bool:
        prim = self.stage.GetPrimAtPath(path)
        return bool(prim) and not prim.GetCustomDataByKey("matfuse")

    def texture_stem(self, material_path: Sdf.Path) -> str:
        """Unique per output, also on case-insensitive filesystems; long or colliding names are cut
        and given a hash of the material's path."""
        stem = _identifier(material_path.name)
        if stem.lower() in self.used_stems or len(stem) > MAX_STEM:
            digest = hashlib.sha256(str(material_path).encode()).hexdigest()[:8]
            stem = f"{stem[:MAX_STEM - 9]}_{digest}"
        self.used_stems.add(stem.lower())
        return stem


def _identifier(text: str) -> str:
    text = re.sub(r"[^A-Za-z0-9_]", "_", text) or "Material"
    return text if not text[0].isdigit() else f"_{text}"


def export_atomic(layer: Sdf.Layer, path: Path, content_named: bool = False) -> Path:
    """Export under a temporary name, flush, read back, rename; with `content_named` the name gets
    the content's hash (`scene.materials.1a2b3c4d.usda`). Returns the final path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fault_point(path)
    tmp = temp_path(path)
    try:
        try:
            exported = layer.Export(str(tmp))
        except Tf.ErrorException as err:  # USD reports a full disk as a multi-line error
            full = "No space left" in str(err)
            raise OSError(errno.ENOSPC if full else errno.EIO, "no space left" if full else "cannot write layer",
                          str(path)) from None
        if not exported:
            raise OSError(errno.EIO, "cannot write layer", str(path))
        sync_file(tmp)
        try:
            readable = bool(Sdf.Layer.OpenAsAnonymous(str(tmp)))
        except Tf.ErrorException:
            readable = False
        if not readable:
            raise OSError(errno.EIO, "the written layer does not read back", str(path))
        final = path.with_name(f"{path.stem}.{file_digest(tmp)[:8]}{path.suffix}") if content_named else path
        os.replace(tmp, final)
        sync_dir(final.parent)
    finally:
        tmp.unlink(missing_ok=True)
    return final
