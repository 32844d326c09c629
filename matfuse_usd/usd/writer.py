"""Authors generated maps as bound UsdPreviewSurface materials in an output layer.

The output is a folder that never touches the source scene:

    OUT/<stem>.usda            root layer: the source's upAxis, metersPerUnit, defaultPrim;
                               sublayers ./<stem>.materials.usda over the source scene
    OUT/<stem>.materials.usda  materials, shader networks, bindings (all `over`s on source prims)
    OUT/textures/              one file per map

Textures are `./`-relative to the materials layer, so they move with the folder; the source
scene is referred to by its absolute path, so the folder can be moved anywhere (a publish
area, a review share) while the library scene stays where it is. Every file is written to a
temporary name and renamed: an interrupted run leaves the previous output, never a torn one.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom, UsdShade

from .. import __version__
from ..maps import MaterialMaps
from ..request import MaterialRequest, RequestError
from ..textures import map_file_name, temp_path, write_maps

TEXTURE_DIR = "textures"

# map name: (UsdPreviewSurface input, its type, UsdUVTexture output, its type, sourceColorSpace)
_MAP_WIRING = {
    "diffuse": ("diffuseColor", Sdf.ValueTypeNames.Color3f, "rgb", Sdf.ValueTypeNames.Float3, "sRGB"),
    "normal": ("normal", Sdf.ValueTypeNames.Normal3f, "rgb", Sdf.ValueTypeNames.Float3, "raw"),
    "roughness": ("roughness", Sdf.ValueTypeNames.Float, "r", Sdf.ValueTypeNames.Float, "raw"),
    "specular": ("specularColor", Sdf.ValueTypeNames.Color3f, "rgb", Sdf.ValueTypeNames.Float3, "sRGB"),
}
_SHADER_PREFIX = "MatFuse"  # our shaders' names, so filling an existing Material never collides


@dataclass
class GeneratedMaterial:
    """Maps for one request, with what produced them (stored in the Material's customData)."""
    request: MaterialRequest
    maps: MaterialMaps
    provenance: dict = field(default_factory=dict)


@dataclass
class OutputPaths:
    root_layer: Path
    materials_layer: Path
    textures: list[Path]
    materials: dict[str, str]  # request prim path -> material prim path


def output_paths(source: str | os.PathLike, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    stem = Path(source).stem
    out_dir = Path(out_dir).resolve()
    return out_dir / f"{stem}.usda", out_dir / f"{stem}.materials.usda"


def write_output(stage: Usd.Stage, out_dir: str | os.PathLike, generated: list[GeneratedMaterial],
                 texture_format: str = "png8", extra_layer_data: dict | None = None) -> OutputPaths:
    """Write textures, the materials layer and the root layer for `stage`'s root layer."""
    source = Path(stage.GetRootLayer().realPath).resolve()
    root_path, materials_path = output_paths(source, out_dir)
    if source in (root_path, materials_path):
        raise RequestError(f"the output folder {Path(out_dir)} would overwrite the source scene",
                           file=str(source))
    materials_layer, textures, materials = author_materials(stage, generated, root_path.parent / TEXTURE_DIR,
                                                            f"./{TEXTURE_DIR}", texture_format)
    _export_atomic(materials_layer, materials_path)
    root = _root_layer([f"./{materials_path.name}", str(source)], stage, extra_layer_data)
    _export_atomic(root, root_path)  # last: a root layer on disk means everything it uses is complete
    return OutputPaths(root_path, materials_path, textures, materials)


def author_materials(stage: Usd.Stage, generated: list[GeneratedMaterial], texture_dir: Path, texture_prefix: str,
                     texture_format: str = "png8") -> tuple[Sdf.Layer, list[Path], dict[str, str]]:
    """Textures on disk, and an anonymous layer holding the materials and bindings (`over`s) for `stage`.

    `texture_prefix` is how the layer's asset paths begin (e.g. "./textures" for a layer saved
    beside the folder)."""
    materials_layer = Sdf.Layer.CreateAnonymous(".usda")
    authoring = Usd.Stage.Open(_root_layer([materials_layer.identifier, stage.GetRootLayer().identifier], stage))
    authoring.SetEditTarget(authoring.GetEditTargetForLocalLayer(materials_layer))
    names = _MaterialNames(stage)
    if not authoring.GetPrimAtPath(names.looks) and any(g.request.target == "geometry" for g in generated):
        UsdGeom.Scope.Define(authoring, names.looks)
    textures, materials = [], {}
    for item in generated:
        req = item.request
        material_path = names.material_path(req)
        stem = names.texture_stem(material_path)
        files = write_maps(item.maps, texture_dir, stem, texture_format)
        textures.extend(files.values())
        material = _author_material(authoring, material_path, stem, req.tileable, texture_format, texture_prefix)
        material.GetPrim().SetCustomDataByKey("matfuse", {"version": __version__, **item.provenance})
        if req.target == "geometry":
            _bind(authoring, req.prim_path, material)
        materials[req.prim_path] = str(material_path)
    return materials_layer, textures, materials


def _root_layer(sublayers: list[str], source_stage: Usd.Stage, extra: dict | None = None) -> Sdf.Layer:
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


def is_output_layer(path: str | os.PathLike) -> bool:
    """Whether a root layer was written by this package (and so may take our thumbnail)."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    return bool(layer) and "matfuse" in layer.customLayerData


def _author_material(stage: Usd.Stage, path: Sdf.Path, stem: str, tileable: bool, texture_format: str,
                     texture_prefix: str = f"./{TEXTURE_DIR}") -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, path)

    # One UsdPreviewSurface in the specular workflow, as MatFuse's maps describe it.
    surface = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}Surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")

    # Texture coordinates from the mesh's `st` primvar.
    st_reader = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}TexCoords"))
    st_reader.CreateIdAttr("UsdPrimvarReader_float2")
    st_reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_output = st_reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    wrap = "repeat" if tileable else "clamp"
    for map_name, (surface_input, input_type, channel, channel_type, colour_space) in _MAP_WIRING.items():
        texture = UsdShade.Shader.Define(stage, path.AppendChild(f"{_SHADER_PREFIX}{map_name.title()}"))
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(
            f"{texture_prefix}/{map_file_name(stem, map_name, texture_format)}")
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_output)
        texture.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        texture.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colour_space)
        if map_name == "normal":  # [0,1] texels to tangent-space [-1,1]
            texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2.0, 2.0, 2.0, 1.0))
            texture.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1.0, -1.0, -1.0, 0.0))
        output = texture.CreateOutput(channel, channel_type)
        surface.CreateInput(surface_input, input_type).ConnectToSource(output)
    return material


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


class _MaterialNames:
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
        stem = _identifier(material_path.name)
        if stem in self.used_stems:
            stem = _identifier(str(material_path).strip("/").replace("/", "_"))
        self.used_stems.add(stem)
        return stem


def _identifier(text: str) -> str:
    text = re.sub(r"[^A-Za-z0-9_]", "_", text) or "Material"
    return text if not text[0].isdigit() else f"_{text}"


def _export_atomic(layer: Sdf.Layer, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        if not layer.Export(str(tmp)):
            raise OSError(f"{path}: cannot write layer")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
