"""Reads `matfuse:` material requests from a composed stage.

Works whether or not the schema plug-in is loaded (a DCC without it): the request is read
from plain namespaced attributes. Every invalid request becomes one `RequestError` naming
the layer file, the prim and the attribute; the other requests go on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from ..maps import MAP_NAMES
from ..request import DEFAULT_MAX_RESOLUTION, MAX_PALETTE_COLOURS, MaterialRequest, RequestError
from ..textures import TextureError, image_size
from .schema import NAMESPACE, SCHEMA_NAME

# USD's legacy colour-space tokens, and the names Gf.ColorSpace knows them by.
_LEGACY_COLOUR_SPACES = {"linear": "lin_rec709_scene", "sRGB": "srgb_rec709_scene", "raw": "raw"}
_SRGB = Gf.ColorSpace(Gf.ColorSpaceNames.SRGBRec709)

# The UsdPreviewSurface input and the map it carries, for reading an edit's source material.
_SURFACE_INPUTS = {"diffuse": "diffuseColor", "normal": "normal", "roughness": "roughness",
                   "specular": "specularColor"}


@dataclass
class RequestScan:
    requests: list[MaterialRequest] = field(default_factory=list)
    errors: list[RequestError] = field(default_factory=list)


def is_request_prim(prim: Usd.Prim) -> bool:
    return prim.HasAPI(SCHEMA_NAME) or bool(prim.GetAuthoredPropertiesInNamespace(NAMESPACE))


def read_requests(stage: Usd.Stage, max_resolution: int = DEFAULT_MAX_RESOLUTION) -> RequestScan:
    """All requests of the composed stage (instance proxies included), in traversal order."""
    scan = RequestScan()
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if not is_request_prim(prim):
            continue
        try:
            scan.requests.append(read_request(prim, max_resolution))
        except RequestError as err:
            scan.errors.append(err)
    return scan


def read_request(prim: Usd.Prim, max_resolution: int = DEFAULT_MAX_RESOLUTION) -> MaterialRequest:
    reader = _AttributeReader(prim)
    if prim.IsA(UsdShade.Material):
        target = "material"
    elif prim.IsA(UsdGeom.Imageable) or prim.IsA(UsdGeom.Subset):
        target = "geometry"
    else:
        raise reader.error("", f"a request must sit on a Mesh, Xform, GeomSubset or Material, "
                               f"not a {prim.GetTypeName() or 'typeless prim'}")

    if prim.IsInstanceProxy():
        raise reader.error("", "the prim is inside an instance, where nothing can be authored: put the "
                               "request on the instance's root prim or make that prim non-instanceable")

    edit_maps = tuple(str(m) for m in reader.get("edit:maps", ()))
    edit_source, source_maps = "", {}
    if edit_maps:
        edit_source, source_maps = reader.edit_source(target)

    request = dict(
        prompt=reader.get("prompt", ""),
        palette=reader.palette(),
        sketch=reader.image_file("sketch"),
        image=reader.image_file("image"),
        seed=int(reader.get("seed", 0)),
        resolution=int(reader.get("resolution", 256)),
        steps=int(reader.get("steps", 50)),
        guidance_scale=float(reader.get("guidanceScale", 5.0)),
        tileable=bool(reader.get("tileable", True)),
        model=reader.get("model", "default") or "default",
        edit_maps=edit_maps,
        edit_mask=reader.image_file("edit:mask"),
        edit_source_maps=source_maps,
        prim_path=str(prim.GetPath()),
        target=target,
        edit_source=edit_source,
    )
    try:
        req = MaterialRequest(**request)
        req.validate(max_resolution)
        return req
    except RequestError as err:
        raise reader.error(err.attribute.removeprefix(f"{NAMESPACE}:"), err.reason) from None


class _AttributeReader:
    """Reads one prim's `matfuse:` properties, turning every problem into a RequestError."""

    def __init__(self, prim: Usd.Prim):
        self.prim = prim

    def error(self, name: str, message: str) -> RequestError:
        prop = self.prim.GetProperty(f"{NAMESPACE}:{name}") if name else None
        file = _authoring_layer(prop) if prop else _authoring_layer(self.prim)
        return RequestError(message, file=file, prim=str(self.prim.GetPath()),
                            attribute=f"{NAMESPACE}:{name}" if name else "")

    def get(self, name: str, default):
        attr = self.prim.GetAttribute(f"{NAMESPACE}:{name}")
        if not attr or not attr.HasValue():
            return default
        value = attr.Get()
        if value is None:
            return default
        if isinstance(default, bool) and not isinstance(value, bool):
            raise self.error(name, f"expected a bool, got {attr.GetTypeName()}")
        if isinstance(default, (int, float)) and not isinstance(default, bool) \
                and not isinstance(value, (int, float)):
            raise self.error(name, f"expected a number, got {attr.GetTypeName()}")
        if isinstance(default, str) and not isinstance(value, str):
            raise self.error(name, f"expected a string, got {attr.GetTypeName()}")
        return value

    def palette(self) -> tuple:
        colours = []
        attr = self.prim.GetAttribute(f"{NAMESPACE}:palette")
        if attr and attr.HasValue():
            space = attr.GetColorSpace() or Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, Usd.ColorSpaceCache())
            space = _LEGACY_COLOUR_SPACES.get(space, space) or Gf.ColorSpaceNames.LinearRec709
            if space != "raw" and not Gf.ColorSpace.IsValid(space):
                raise self.error("palette", f"unknown colorSpace {space!r}")
            for value in attr.Get():
                rgb = tuple(float(c) for c in value)
                if space not in ("raw", Gf.ColorSpaceNames.SRGBRec709):
                    if not all(0.0 <= c <= 1.0 for c in rgb):
                        raise self.error("palette", f"colour {rgb} is outside [0, 1]")
                    rgb = tuple(Gf.Color(Gf.Color(Gf.Vec3f(*rgb), Gf.ColorSpace(space)), _SRGB).GetRGB())
                colours.append(rgb)
        for text in self.get("palette:hex", []):
            colours.append(self._hex(str(text)))
        if len(colours) > MAX_PALETTE_COLOURS:
            raise self.error("palette", f"{len(colours)} colours given, at most {MAX_PALETTE_COLOURS}")
        for rgb in colours:
            if not all(-1e-6 <= c <= 1.0 + 1e-6 for c in rgb):
                raise self.error("palette", f"colour {tuple(round(c, 4) for c in rgb)} is outside [0, 1]")
        return tuple(tuple(min(max(c, 0.0), 1.0) for c in rgb) for rgb in colours)

    def _hex(self, text: str) -> tuple[float, float, float]:
        digits = text.strip().removeprefix("#")
        if len(digits) != 6 or any(c not in "0123456789abcdefABCDEF" for c in digits):
            raise self.error("palette:hex", f"{text!r} is not a #rrggbb colour")
        return tuple(int(digits[i:i + 2], 16) / 255.0 for i in (0, 2, 4))

    def image_file(self, name: str) -> str | None:
        attr = self.prim.GetAttribute(f"{NAMESPACE}:{name}")
        if not attr or not attr.HasValue():
            return None
        asset = attr.Get()
        if not isinstance(asset, Sdf.AssetPath):
            raise self.error(name, f"expected an asset path, got {attr.GetTypeName()}")
        if not asset.path:
            return None
        if not asset.resolvedPath:
            raise self.error(name, f"file not found: {asset.path}")
        try:
            image_size(asset.resolvedPath)
        except TextureError as err:
            raise self.error(name, f"unreadable image {asset.path}: {err.args[0].split(': ', 1)[-1]}") from None
        return asset.resolvedPath

    def edit_source(self, target: str) -> tuple[str, dict[str, str]]:
        rel = self.prim.GetRelationship(f"{NAMESPACE}:edit:source")
        targets = rel.GetForwardedTargets() if rel else []
        if not targets:
            if target != "material":
                raise self.error("edit:source", "matfuse:edit:maps is set but no source Material is given")
            material = UsdShade.Material(self.prim)
        else:
            source = self.prim.GetStage().GetPrimAtPath(targets[0])
            if not source or not source.IsA(UsdShade.Material):
                kind = source.GetTypeName() if source else "missing prim"
                raise self.error("edit:source", f"{targets[0]} is not a Material ({kind})")
            material = UsdShade.Material(source)
        return str(material.GetPath()), _material_texture_files(material)


def _material_texture_files(material: UsdShade.Material) -> dict[str, str]:
    """{map name: resolved file} of the textures feeding the material's UsdPreviewSurface."""
    shader = material.ComputeSurfaceSource()[0]
    files = {}
    if not shader:
        return files
    for map_name in MAP_NAMES:
        surface_input = shader.GetInput(_SURFACE_INPUTS[map_name])
        if not surface_input:
            continue
        for source in surface_input.GetConnectedSources()[0]:
            file_input = UsdShade.Shader(source.source.GetPrim()).GetInput("file")
            asset = file_input.Get() if file_input else None
            if isinstance(asset, Sdf.AssetPath) and asset.resolvedPath:
                files[map_name] = asset.resolvedPath
    return files


def _authoring_layer(obj) -> str:
    """The file of the strongest opinion on a prim or property."""
    stack = obj.GetPropertyStack() if isinstance(obj, Usd.Property) else obj.GetPrimStack()
    for spec in stack:
        layer = spec.layer
        return layer.realPath or layer.identifier
    return ""


def describe(request: MaterialRequest) -> str:
    """One line for `matfuse-usd requests`."""
    parts = [request.prim_path, f"({request.target})"]
    if request.prompt:
        parts.append(f'prompt="{request.prompt}"')
    if request.palette:
        parts.append("palette=" + ",".join("#%02x%02x%02x" % tuple(round(c * 255) for c in rgb)
                                           for rgb in request.palette))
    for name in ("sketch", "image"):
        if getattr(request, name):
            parts.append(f"{name}={Path(getattr(request, name)).name}")
    if request.is_edit:
        parts.append(f"edit={request.edit_source}[{','.join(request.edit_maps)}]")
    parts.append(f"{request.resolution}px seed={request.seed} steps={request.steps} "
                 f"guidance={request.guidance_scale:g}{' tileable' if request.tileable else ''}")
    return " ".join(parts)
