"""Bound UsdPreviewSurface -> `Surface`: plain values and texel arrays pyrender can draw.

Textures are decoded as USD says: `sourceColorSpace` sRGB (or `auto` on 8-bit colour images)
is decoded to linear, then the texture's `scale` and `bias` apply; `UsdTransform2d` on `st`
is kept for the mesh's texture coordinates. The specular workflow is converted per texel to
metallic/roughness with `MaterialMaps.to_metallic_roughness`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdShade

from ..imaging_libraries import cv2, oiio
from ..maps import MaterialMaps, linear_to_srgb, srgb_to_linear
from ..textures import TextureError, read_image

log = logging.getLogger(__name__)
MAX_TEXTURE = 2048  # texels a side drawn; larger textures (4K maps) are area-averaged down when read
WRAP_MODES = {"repeat": "repeat", "mirror": "mirror", "clamp": "clamp", "black": "clamp", "useMetadata": "repeat"}


@dataclass
class Texture:
    texels: np.ndarray  # (H, W, C) linear values after scale and bias
    wrap: tuple[str, str] = ("repeat", "repeat")


@dataclass
class Surface:
    """What the preview renders: each channel a constant or a `Texture`, in linear values."""
    base_color: np.ndarray | Texture = field(default_factory=lambda: np.full(3, 0.18, np.float32))
    metallic: float | Texture = 0.0
    roughness: float | Texture = 0.5
    normal: Texture | None = None  # tangent-space vectors in [-1, 1]
    occlusion: Texture | None = None
    opacity: float | Texture = 1.0
    opacity_threshold: float = 0.0  # above 0: a cut-out at this opacity (UsdPreviewSurface), else blended
    emissive: np.ndarray | Texture = field(default_factory=lambda: np.zeros(3, np.float32))
    varname: str = "st"
    st_transform: np.ndarray | None = None  # (3, 3) on homogeneous st
    warnings: list[str] = field(default_factory=list)


class TextureCache:
    """Texture files read once, and one Surface per (material, fallback colour): meshes that share
    a material share its Surface, so the renderer can merge them."""

    def __init__(self):
        self.images: dict[str, np.ndarray | None] = {}
        self.surfaces: dict[tuple, Surface] = {}

    def surface(self, material: UsdShade.Material | None, fallback_colour=None) -> Surface:
        key = (str(material.GetPath()) if material else "",
               None if fallback_colour is None else tuple(np.asarray(fallback_colour, float).round(6)))
        if key not in self.surfaces:
            self.surfaces[key] = surface_for(material, self, fallback_colour)
        return self.surfaces[key]

    def read(self, path: str) -> np.ndarray | None:
        if path not in self.images:
            try:
                self.images[path] = _at_most(read_image(path), MAX_TEXTURE)
            except TextureError as err:
                self.images[path] = None
                log.warning("%s", err)
        return self.images[path]


def _at_most(image: np.ndarray, size: int) -> np.ndarray:
    h, w = image.shape[:2]
    if max(h, w) <= size:
        return image
    shape = (max(1, round(w * size / max(h, w))), max(1, round(h * size / max(h, w))))
    small = cv2.resize(image, shape, interpolation=cv2.INTER_AREA)
    return small if small.ndim == 3 else small[..., None]


def surface_for(material: UsdShade.Material | None, cache: TextureCache, fallback_colour=None) -> Surface:
    """The preview surface of a bound material (or a grey / displayColor one when unbound)."""
    surface = Surface()
    if fallback_colour is not None:
        surface.base_color = np.asarray(fallback_colour, np.float32)
    if not material:
        return surface
    shader = material.ComputeSurfaceSource()[0]
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        what = shader.GetIdAttr().Get() if shader else "no surface shader"
        colour = _constant(shader, "diffuseColor") if shader else None
        if colour is not None:
            surface.base_color = np.asarray(colour, np.float32)
        surface.warnings.append(f"{material.GetPath()}: unsupported surface ({what}); drawn with "
                                f"{'its diffuseColor' if colour is not None else 'a neutral grey'}")
        return surface

    reader = _InputReader(shader, cache, surface)
    diffuse = reader.value("diffuseColor", (0.18, 0.18, 0.18), channels=3)
    roughness = reader.value("roughness", 0.5, channels=1)
    if reader.int("useSpecularWorkflow") == 1:
        specular = reader.value("specularColor", (0.0, 0.0, 0.0), channels=3)
        base, metallic, roughness = _specular_to_metallic(diffuse, specular, roughness)
        surface.base_color, surface.metallic, surface.roughness = base, metallic, roughness
    else:
        surface.base_color = diffuse
        surface.metallic = reader.value("metallic", 0.0, channels=1)
        surface.roughness = roughness
    normal = reader.value("normal", None, channels=3)
    surface.normal = normal if isinstance(normal, Texture) else None
    occlusion = reader.value("occlusion", None, channels=1)
    surface.occlusion = occlusion if isinstance(occlusion, Texture) else None
    opacity = reader.value("opacity", 1.0, channels=1)
    surface.opacity = opacity if isinstance(opacity, Texture) else float(opacity)
    surface.opacity_threshold = float(reader.value("opacityThreshold", 0.0, channels=1) or 0.0)
    emissive = reader.value("emissiveColor", (0.0, 0.0, 0.0), channels=3)
    surface.emissive = emissive if isinstance(emissive, Texture) else np.asarray(emissive, np.float32)
    displacement = material.GetDisplacementOutput()
    if displacement and displacement.HasConnectedSource():
        surface.warnings.append(f"{material.GetPath()}: displacement is not drawn (the thumbnail shows the surface "
                                "undisplaced)")
    return surface


def _constant(shader: UsdShade.Shader, name: str):
    inp = shader.GetInput(name)
    return inp.Get() if inp and not inp.HasConnectedSource() else None


class _InputReader:
    def __init__(self, shader: UsdShade.Shader, cache: TextureCache, surface: Surface):
        self.shader, self.cache, self.surface = shader, cache, surface
        self.textured = False  # whether a texture has set the mesh's coordinates yet

    def int(self, name: str) -> int:
        inp = self.shader.GetInput(name)
        value = inp.Get() if inp else None
        return int(value) if value is not None else 0

    def value(self, name: str, default, channels: int):
        inp = self.shader.GetInput(name)
        if not inp:
            return _as_array(default, channels)
        for attr in inp.GetValueProducingAttributes():
            if UsdShade.Output.IsOutput(attr):
                source = UsdShade.Shader(attr.GetPrim())
                output = UsdShade.Output(attr).GetBaseName()
                if source.GetIdAttr().Get() == "UsdUVTexture":
                    texture = self._texture(source, output, channels)
                    if texture is not None:
                        return texture
                    fallback = source.GetInput("fallback")
                    if fallback and fallback.Get() is not None:
                        return _pick(np.asarray(fallback.Get(), np.float32), output, channels)
                    return _as_array(default, channels)
                if source.GetIdAttr().Get() == "UsdPrimvarReader_float3":
                    return _as_array(default, channels)
            elif attr.Get() is not None:
                return _as_array(attr.Get(), channels)
        return _as_array(default, channels)

    def _texture(self, tex: UsdShade.Shader, output: str, channels: int) -> Texture | None:
        file_input = tex.GetInput("file")
        asset = file_input.Get() if file_input else None
        if not isinstance(asset, Sdf.AssetPath) or not asset.resolvedPath:
            self.surface.warnings.append(f"{tex.GetPath()}: texture {getattr(asset, 'path', '')!r} not found; "
                                         f"drawn with its fallback")
            return None
        image = self.cache.read(asset.resolvedPath)
        if image is None:
            self.surface.warnings.append(f"{tex.GetPath()}: unreadable texture {asset.path}; drawn with its fallback")
            return None
        rgba = _to_rgba(image)
        space = _input_value(tex, "sourceColorSpace", "auto")
        if space == "sRGB" or (space == "auto" and image.shape[2] >= 3 and _is_8bit(asset.resolvedPath)):
            rgba[..., :3] = srgb_to_linear(rgba[..., :3])
        scale = np.asarray(_input_value(tex, "scale", (1, 1, 1, 1)), np.float32)
        bias = np.asarray(_input_value(tex, "bias", (0, 0, 0, 0)), np.float32)
        rgba = rgba * scale + bias
        own = self._st_chain(tex)
        if not np.allclose(own, self.surface.st_transform if self.surface.st_transform is not None else np.eye(3)):
            rgba = _resampled(rgba, own @ np.linalg.inv(self.surface.st_transform if self.surface.st_transform
                                                         is not None else np.eye(3)))
        wrap = tuple(WRAP_MODES.get(str(_input_value(tex, w, "useMetadata")), "repeat") for w in ("wrapS", "wrapT"))
        texture = _pick(rgba, output, channels)
        texture.wrap = wrap
        return texture

    def _st_chain(self, tex: UsdShade.Shader) -> np.ndarray:
        """The texture's UsdTransform2d on `st` ((3, 3), identity without one). The first textured
        input sets the mesh's primvar and transform (applied to its coordinates, exactly); a
        texture with a different transform is resampled into that one's space (`_resampled`)."""
        transform, varname = np.eye(3), None
        st = tex.GetInput("st")
        for attr in (st.GetValueProducingAttributes() if st else []):
            if not UsdShade.Output.IsOutput(attr):
                continue
            node = UsdShade.Shader(attr.GetPrim())
            node_id = node.GetIdAttr().Get()
            if node_id == "UsdTransform2d":
                s = np.asarray(_input_value(node, "scale", (1, 1)), np.float64)
                r = np.radians(float(_input_value(node, "rotation", 0.0)))
                t = np.asarray(_input_value(node, "translation", (0, 0)), np.float64)
                c, sn = np.cos(r), np.sin(r)
                transform = np.array([[c * s[0], -sn * s[1], t[0]], [sn * s[0], c * s[1], t[1]], [0, 0, 1]])
                inner = node.GetInput("in")
                for a in (inner.GetValueProducingAttributes() if inner else []):
                    if UsdShade.Output.IsOutput(a):
                        varname = UsdShade.Shader(a.GetPrim())
            elif node_id and node_id.startswith("UsdPrimvarReader"):
                varname = node
        if not self.textured:
            self.textured = True
            self.surface.st_transform = None if np.allclose(transform, np.eye(3)) else transform
            if varname is not None:
                self._varname(varname)
        return transform

    def _varname(self, reader: UsdShade.Shader) -> None:
        name = _input_value(reader, "varname", "st")
        self.surface.varname = str(name) if name else "st"


def _resampled(rgba: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """Texels as seen through the mesh's coordinates: texel st in the mesh's (transformed) space
    reads the texture at `relative` @ st, with wrap-around. Row 0 is the image's top, st's v = 1."""
    h, w = rgba.shape[:2]
    v, u = (np.mgrid[0:h, 0:w].astype(np.float64) + 0.5)
    st = np.stack([u / w, 1 - v / h, np.ones_like(u)], axis=-1) @ relative.T
    map_x = (st[..., 0] * w - 0.5).astype(np.float32)
    map_y = ((1 - st[..., 1]) * h - 0.5).astype(np.float32)
    out = cv2.remap(rgba.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(h, w, -1)


def _input_value(shader: UsdShade.Shader, name: str, default):
    inp = shader.GetInput(name)
    if not inp:
        return default
    for attr in inp.GetValueProducingAttributes():
        if not UsdShade.Output.IsOutput(attr) and attr.Get() is not None:
            return attr.Get()
    return default


def _is_8bit(path: str) -> bool:
    inp = oiio.ImageInput.open(path)
    if inp is None:
        return True
    fmt = inp.spec().format
    inp.close()
    return fmt == oiio.UINT8


def _to_rgba(image: np.ndarray) -> np.ndarray:
    c = image.shape[2]
    if c == 1:
        rgb = np.repeat(image, 3, axis=2)
        return np.concatenate([rgb, np.ones_like(image)], axis=2)
    if c == 2:
        return np.concatenate([np.repeat(image[..., :1], 3, axis=2), image[..., 1:2]], axis=2)
    if c == 3:
        return np.concatenate([image, np.ones_like(image[..., :1])], axis=2)
    return image[..., :4].copy()


def _pick(rgba: np.ndarray, output: str, channels: int):
    """A UsdUVTexture output (rgb, r, g, b, a) as `channels` channels."""
    index = {"r": 0, "g": 1, "b": 2, "a": 3}
    arr = np.asarray(rgba, np.float32)
    if output in index:
        picked = arr[..., index[output]:index[output] + 1] if arr.ndim == 3 else arr[index[output]:index[output] + 1]
    else:
        picked = arr[..., :3] if arr.ndim == 3 else arr[:3]
    if arr.ndim == 1:
        return float(picked[0]) if channels == 1 else np.resize(picked, 3)
    if channels == 1:
        return Texture(picked[..., :1])
    return Texture(np.repeat(picked, 3, axis=2) if picked.shape[2] == 1 else picked)


def _as_array(value, channels: int):
    if value is None:
        return None
    if channels == 1:
        return float(np.asarray(value, np.float32).reshape(-1)[0])
    return np.asarray(value, np.float32).reshape(-1)[:3]


def _specular_to_metallic(diffuse, specular, roughness):
    """Either input may be a constant or a texture; textures are resampled to one size."""
    arrays = [x.texels if isinstance(x, Texture) else None for x in (diffuse, specular, roughness)]
    size = max((a.shape[:2] for a in arrays if a is not None), default=(1, 1), key=lambda s: s[0] * s[1])

    def grid(x, channels):
        if isinstance(x, Texture):
            t = x.texels[..., :channels]
            if t.shape[:2] != size:
                t = cv2.resize(t, (size[1], size[0]), interpolation=cv2.INTER_LINEAR).reshape(*size, channels)
            return t
        return np.broadcast_to(np.asarray(x, np.float32).reshape(1, 1, -1)[..., :channels], (*size, channels))

    maps = MaterialMaps(diffuse=linear_to_srgb(grid(diffuse, 3)), normal=np.full((*size, 3), 0.5, np.float32),
                        roughness=np.clip(grid(roughness, 1), 0, 1), specular=linear_to_srgb(grid(specular, 3)))
    base, metallic, rough = maps.to_metallic_roughness()
    textured = any(a is not None for a in arrays)
    wrap = next((x.wrap for x in (diffuse, specular, roughness) if isinstance(x, Texture)), ("repeat", "repeat"))
    if not textured:
        return srgb_to_linear(base[0, 0]), float(metallic[0, 0, 0]), float(rough[0, 0, 0])
    return Texture(srgb_to_linear(base), wrap), Texture(metallic, wrap), Texture(rough, wrap)


__all__ = ["Surface", "Texture", "TextureCache", "surface_for", "Usd"]
