"""Reads `matfuse:` material requests from a composed stage.

Works whether or not the schema plug-in is loaded (a DCC without it): the request is read
from plain namespaced attributes. Every invalid request becomes one `RequestError` naming
the layer file, the prim and the attribute; the other requests go on.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from ..errors import printable
from ..textures import image_size
from ..maps import MAP_NAMES
from ..limits import DEFAULT_MAX_RESOLUTION, MAX_EXTENT, MAX_GUIDANCE, MAX_PALETTE_COLOURS, MAX_SEED, MAX_STEPS
from ..request import MaterialRequest, RequestError
from .attributes import (DEFAULT_MAX_IMAGE_PIXELS, asset_path, check_image_file, check_number, check_type,
                         local_file, unknown_properties)
from .scene import require_stage
from .schema import NAMESPACE, SCHEMA_NAME

# A request's defaults are MaterialRequest's (the schema declares the same: tests/test_schema.py checks).
DEFAULTS = {f.name: f.default for f in fields(MaterialRequest)}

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
    warnings: list[RequestError] = field(default_factory=list)  # e.g. misspelled attributes


def is_request_prim(prim: Usd.Prim) -> bool:
    return prim.HasAPI(SCHEMA_NAME) or bool(prim.GetAuthoredPropertiesInNamespace(NAMESPACE))


def request_prims(stage: Usd.Stage):
    """The prims that ask for a material, in traversal order of the composed stage (instance proxies
    included): the prims `read_requests` reads."""
    require_stage(stage, "request_prims")
    return [prim for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))
            if is_request_prim(prim)]


def read_requests(stage: Usd.Stage, max_resolution: int = DEFAULT_MAX_RESOLUTION,
                  max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> RequestScan:
    """All requests of the composed stage (instance proxies included), in traversal order. A request
    that cannot be read, for whatever reason, is one error; the others are still read."""
    require_stage(stage, "read_requests")
    scan = RequestScan()
    for prim in request_prims(stage):
        reader = _AttributeReader(prim, max_image_pixels)
        scan.warnings += [reader.error(name.removeprefix(f"{NAMESPACE}:"), hint)
                          for name, hint in unknown_properties(prim)]
        try:
            scan.requests.append(read_request(prim, max_resolution, max_image_pixels))
        except RequestError as err:
            scan.errors.append(err)
        except Exception as err:  # noqa: BLE001  (a reader bug must not lose the other requests)
            scan.errors.append(reader.error("", f"cannot read the request: {type(err).__name__}: {err}"))
    return scan


def read_request(prim: Usd.Prim, max_resolution: int = DEFAULT_MAX_RESOLUTION,
                 max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> MaterialRequest:
    reader = _AttributeReader(prim, max_image_pixels)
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
    unknown = [m for m in edit_maps if m not in MAP_NAMES]
    if unknown:
        raise reader.error("edit:maps", f"unknown map {unknown[0]!r} (expected {', '.join(MAP_NAMES)})")
    edit_source, source_maps, source_size = "", {}, None
    if edit_maps:
        edit_source, source_maps, source_size = reader.edit_source(target, max_resolution)

    photo = reader.image_file("photo")
    # A photo material is the photo's size unless a resolution is authored (a schema fallback is not).
    photo_fit = str(reader.get("photo:fit", DEFAULTS["photo_fit"]))
    photo_size = reader.photo_size(photo, photo_fit) if photo else None
    own_size = photo_size if photo_size and not reader.authored("resolution") else None
    if own_size and own_size > max_resolution:  # the user set no resolution: name the photo, not the attribute
        raise reader.error("photo", f"the photo makes a {own_size} px material, above the resolution cap of "
                                    f"{max_resolution} (--max-resolution); author matfuse:resolution to make it "
                                    "smaller, or raise the cap")
    request = dict(
        prompt=reader.get("prompt", DEFAULTS["prompt"]),
        palette=reader.palette(),
        sketch=reader.image_file("sketch"),
        image=reader.image_file("image"),
        image_mode=str(reader.get("image:mode", DEFAULTS["image_mode"])),
        photo=photo,
        photo_fit=photo_fit,
        seed=reader.number("seed", DEFAULTS["seed"], 0, MAX_SEED),
        resolution=source_size or own_size or reader.number("resolution", DEFAULTS["resolution"], 8, 2**31),  # validate() caps it
        extent=float(reader.number("extent", DEFAULTS["extent"], 0.0, MAX_EXTENT)),  # validate() refuses 0
        steps=reader.number("steps", DEFAULTS["steps"], 1, MAX_STEPS),
        guidance_scale=float(reader.number("guidanceScale", DEFAULTS["guidance_scale"], 0.0, MAX_GUIDANCE)),
        sampler=str(reader.get("sampler", DEFAULTS["sampler"])),
        tileable=bool(reader.get("tileable", DEFAULTS["tileable"])),
        priors=str(reader.get("priors", DEFAULTS["priors"])),
        model=reader.model(),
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


_ANIMATED = (Usd.ResolveInfoSourceTimeSamples, Usd.ResolveInfoSourceValueClips)


class _AttributeReader:
    """Reads one prim's `matfuse:` properties, turning every problem into a RequestError."""

    def __init__(self, prim: Usd.Prim, max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS):
        self.prim = prim
        self.max_image_pixels = max_image_pixels

    def error(self, name: str, message: str) -> RequestError:
        prop = self.prim.GetProperty(f"{NAMESPACE}:{name}") if name else None
        file = _authoring_layer(prop) if prop else _authoring_layer(self.prim)
        return RequestError(message, file=file, prim=str(self.prim.GetPath()),
                            attribute=f"{NAMESPACE}:{name}" if name else "")

    def attribute(self, name: str) -> Usd.Attribute | None:
        """The attribute when it has a value of an accepted type; None when it has no value."""
        prop = self.prim.GetProperty(f"{NAMESPACE}:{name}")
        if not prop:
            return None
        if not isinstance(prop, Usd.Attribute):
            raise self.error(name, "expected an attribute, got a relationship")
        if not prop.HasValue():
            return None
        if prop.GetResolveInfo().GetSource() in _ANIMATED:  # a default-time read would find only the fallback
            raise self.error(name, "is authored only as time samples; a request is read at the default time: "
                                   "author a default value")
        if prop.Get() is None:
            return None
        problem = check_type(name, prop)
        if problem:
            raise self.error(name, problem)
        return prop

    def get(self, name: str, default):
        attr = self.attribute(name)
        return default if attr is None else attr.Get()

    def number(self, name: str, default, lo, hi):
        value = self.get(name, default)
        problem = check_number(value, lo, hi)
        if problem:
            raise self.error(name, problem)
        return value

    def model(self) -> str:
        """'default', or a model folder; a relative folder is relative to the layer that authored it."""
        attr = self.attribute("model")
        if attr is None:
            return "default"
        value = attr.Get()
        text = (value.path if isinstance(value, Sdf.AssetPath) else str(value)).strip()
        if text in ("", "default"):
            return "default"
        layer = _strongest_layer(attr)
        try:
            folder = Path(text).expanduser()
        except RuntimeError:  # "~user" of no known user: taken literally
            folder = Path(text)
        if not folder.is_absolute() and layer is not None and layer.realPath:
            folder = Path(layer.realPath).parent / folder
        if not (folder / "config.json").is_file():
            raise self.error("model", f"no model folder at {folder}: a scene may name 'default' or a folder "
                                      "with config.json and model.safetensors")
        return str(folder)

    def palette(self) -> tuple:
        colours = []
        attr = self.attribute("palette")
        if attr is not None:
            space = attr.GetColorSpace() or Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, Usd.ColorSpaceCache())
            space = _LEGACY_COLOUR_SPACES.get(space, space) or Gf.ColorSpaceNames.LinearRec709
            if space != "raw" and not Gf.ColorSpace.IsValid(space):
                raise self.error("palette", f"unknown colorSpace {space!r}")
            for value in attr.Get():
                rgb = tuple(float(c) for c in value)
                if not all(math.isfinite(c) for c in rgb):
                    raise self.error("palette", f"colour {rgb} is not finite")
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
        attr = self.attribute(name)
        asset = asset_path(attr) if attr is not None else None
        if asset is None or not asset.path:
            return None
        if not asset.resolvedPath:
            raise self.error(name, f"file not found: {asset.path}")
        try:
            path = local_file(asset.resolvedPath)  # a file inside a .usdz is read from the package
            check_image_file(path, self.max_image_pixels, label=asset.path)
        except RequestError as err:
            raise self.error(name, err.reason) from None
        return path

    def authored(self, name: str) -> bool:
        prop = self.prim.GetAttribute(f"{NAMESPACE}:{name}")
        return bool(prop) and prop.HasAuthoredValue()

    def photo_size(self, path: str, fit: str) -> int:
        """The side of the square a photo becomes (matfuse:photo:fit: its short side cropped, its long
        side mirrored), the size its material is made at when no resolution is authored."""
        width, height = image_size(path)
        side = max(width, height) if fit == "mirror" else min(width, height)
        if side % 8 and not self.authored("resolution"):
            raise self.error("photo", f"{printable(Path(path).name)} is {width}x{height}, whose "
                                      f"{'long' if fit == 'mirror' else 'short'} side is not a multiple of 8: "
                                      f"author matfuse:resolution to resample it")
        return side

    def edit_source(self, target: str, max_resolution: int = DEFAULT_MAX_RESOLUTION) -> tuple[str, dict[str, str], int]:
        """The source Material's path, {map: file} and size in pixels, each file checked as an image
        input is (regular file, pixel cap) and its size against the resolution cap: an edit runs at
        its source's size."""
        rel = self.prim.GetRelationship(f"{NAMESPACE}:edit:source")
        targets = rel.GetForwardedTargets() if rel else []
        if not targets:
            if target != "material":
                raise self.error("edit:maps", "is set but no matfuse:edit:source Material is given")
            material = UsdShade.Material(self.prim)
        else:
            source = self.prim.GetStage().GetPrimAtPath(targets[0])
            if not source or not source.IsA(UsdShade.Material):
                kind = source.GetTypeName() if source else "missing prim"
                raise self.error("edit:source", f"{targets[0]} is not a Material ({kind})")
            material = UsdShade.Material(source)
        try:
            files = _material_texture_files(material)
        except RequestError as err:
            raise self.error("edit:source", err.reason) from None
        size = None
        for map_name, path in files.items():
            where = f"{material.GetPath()} {map_name} texture {Path(path).name}"
            try:
                check_image_file(path, self.max_image_pixels, label=where)
            except RequestError as err:
                raise self.error("edit:source", err.reason) from None
            width, height = image_size(path)
            if max(width, height) > max_resolution:
                raise self.error("edit:source", f"{printable(where)} is {width}x{height}, above the resolution "
                                                f"cap of {max_resolution} (an edit runs at its source's size)")
            if width != height or width % 8:
                raise self.error("edit:source", f"{printable(where)} is {width}x{height}: an edit's source maps "
                                                f"must be square, a multiple of 8 pixels (an edit runs at their size)")
            size = size or width
        return str(material.GetPath()), files, size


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
                files[map_name] = local_file(asset.resolvedPath)
    return files


def _strongest_layer(obj) -> Sdf.Layer | None:
    """The layer of the strongest opinion on a prim or property."""
    stack = obj.GetPropertyStack() if isinstance(obj, Usd.Property) else obj.GetPrimStack()
    return stack[0].layer if stack else None


def _authoring_layer(obj) -> str:
    """The file of the strongest opinion on a prim or property."""
    layer = _strongest_layer(obj)
    return (layer.realPath or layer.identifier) if layer else ""


def describe(request: MaterialRequest) -> str:
    """The request's line for `matfuse-usd requests`."""
    parts = [request.prim_path, f"({request.target})"]
    if request.prompt:
        parts.append(f"prompt={printable(json.dumps(request.prompt, ensure_ascii=False))}")
    if request.palette:
        parts.append("palette=" + ",".join("#%02x%02x%02x" % tuple(round(c * 255) for c in rgb)
                                           for rgb in request.palette))
    for name in ("sketch", "image", "photo"):
        if getattr(request, name):
            parts.append(f"{name}={printable(Path(getattr(request, name)).name)}")
    if request.is_edit:
        parts.append(f"edit={request.edit_source}[{','.join(request.edit_maps)}]")
    extent = f" extent={request.extent:g}" if request.extent != 1.0 and not request.is_edit else ""
    parts.append(f"{request.resolution}px{extent} seed={request.seed} {request.sampler} steps={request.steps} "
                 f"guidance={request.guidance_scale:g}{' tileable' if request.tileable else ''}"
                 f"{' priors=off' if request.priors == 'off' else ''}")
    return " ".join(parts)


def describe_reading(request: MaterialRequest) -> str | None:
    """What the request's prompt was read as (matfuse_usd/priors), for the line under its own; None
    where nothing was read (no prompt, priors off, a photo or an edit)."""
    reading = request.reading
    if reading is None or not request.prompt:
        return None
    authored = " (the authored palette wins)" if request.palette and reading.palette_source is not None else ""
    return f"prompt read as: {reading.summary()}{authored}"
