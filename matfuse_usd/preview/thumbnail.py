"""Scene thumbnails with pyrender over OSMesa, registered with `UsdMedia.AssetPreviewsAPI`."""

from __future__ import annotations

import atexit
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import gl  # noqa: F401  (sets PYOPENGL_PLATFORM and the Mesa shader cache before OpenGL loads)

import pyrender  # noqa: E402
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdMedia  # noqa: E402

from ..maps import linear_to_srgb  # noqa: E402
from ..textures import sync_file, temp_path, write_image  # noqa: E402
from .geometry import DrawMesh, _matrix, merge_static, stage_meshes, z_up_to_y_up  # noqa: E402
from .shading import Surface, Texture  # noqa: E402

log = logging.getLogger(__name__)
MAX_SIZE = 4096
BACKGROUND = (0.22, 0.23, 0.25)
_GL_WRAP = {"repeat": 10497, "clamp": 33071, "mirror": 33648}  # GL_REPEAT, GL_CLAMP_TO_EDGE, GL_MIRRORED_REPEAT


class ThumbnailError(Exception):
    pass


@dataclass
class Frame:
    image: np.ndarray  # (size, size, 3) float32 sRGB
    camera_pose: np.ndarray  # (4, 4) camera to world (Y up)
    yfov: float
    warnings: list[str]

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3), Y up -> pixel (x, y) positions (N, 2), row 0 at the top."""
        h = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.linalg.inv(self.camera_pose).T
        f = 1.0 / np.tan(self.yfov / 2)
        size = self.image.shape[0]
        x = (h[:, 0] / -h[:, 2]) * f
        y = (h[:, 1] / -h[:, 2]) * f
        return np.stack([(x + 1) / 2 * size, (1 - y) / 2 * size], axis=1)


def render_stage(stage: Usd.Stage, size: int = 512, camera: str | None = None, max_size: int = MAX_SIZE) -> Frame:
    """Render the composed stage; warnings (unsupported shaders, unreadable textures) are logged and kept."""
    if not 16 <= size <= max_size:
        raise ThumbnailError(f"--size {size} is outside 16..{max_size}")
    meshes, warnings = stage_meshes(stage)
    meshes, merge_warnings = merge_static(meshes)
    warnings += merge_warnings
    for w in warnings:
        log.warning("%s", w)
    if not meshes:
        raise ThumbnailError(f"{stage.GetRootLayer().identifier}: no renderable geometry")
    scene = pyrender.Scene(bg_color=(*BACKGROUND, 1.0), ambient_light=(0.18, 0.18, 0.18))
    for mesh in meshes:
        _add_mesh(scene, mesh)
    lo, hi = _bounds(meshes)
    cam, pose = _camera(stage, camera, lo, hi)
    scene.add(cam, pose=pose)
    if not _add_usd_lights(scene, stage):
        _add_default_rig(scene, pose)
    color, _ = _renderer(size).render(scene, flags=pyrender.RenderFlags.SHADOWS_DIRECTIONAL)
    return Frame(color.astype(np.float32) / 255.0, pose, float(cam.yfov), warnings)


_RENDERERS: dict[int, pyrender.OffscreenRenderer] = {}


def _renderer(size: int) -> pyrender.OffscreenRenderer:
    """One GL context per size, kept: creating one costs more than a frame."""
    if size not in _RENDERERS:
        if not _RENDERERS:
            atexit.register(_release_renderers)
        _RENDERERS[size] = pyrender.OffscreenRenderer(size, size)
    return _RENDERERS[size]


def _release_renderers() -> None:
    """Delete GL contexts before interpreter shutdown tears PyOpenGL down under them."""
    while _RENDERERS:
        _RENDERERS.popitem()[1].delete()


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(x, np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _texture(texels: np.ndarray, wrap) -> pyrender.Texture:
    sampler = pyrender.Sampler(wrapS=_GL_WRAP[wrap[0]], wrapT=_GL_WRAP[wrap[1]])
    return pyrender.Texture(source=texels, source_channels="RGB" if texels.shape[2] == 3 else "RGBA", sampler=sampler)


def _material(surface: Surface) -> pyrender.MetallicRoughnessMaterial:
    kw = {"alphaMode": "BLEND" if surface.opacity < 0.999 else "OPAQUE", "doubleSided": True,
          "emissiveFactor": surface.emissive.tolist()}
    if isinstance(surface.base_color, Texture):  # pyrender decodes base colour from sRGB itself
        kw["baseColorTexture"] = _texture(_u8(linear_to_srgb(surface.base_color.texels[..., :3])), surface.base_color.wrap)
        kw["baseColorFactor"] = [1.0, 1.0, 1.0, surface.opacity]
    else:
        kw["baseColorFactor"] = [*np.asarray(surface.base_color, float).tolist()[:3], surface.opacity]
    textured_mr = isinstance(surface.metallic, Texture) or isinstance(surface.roughness, Texture)
    if textured_mr:  # glTF layout: roughness in G, metallic in B
        ref = surface.metallic if isinstance(surface.metallic, Texture) else surface.roughness
        h, w = ref.texels.shape[:2]
        grid = lambda x: x.texels[..., 0] if isinstance(x, Texture) else np.full((h, w), float(x))  # noqa: E731
        rough, metal = grid(surface.roughness), grid(surface.metallic)
        if rough.shape != metal.shape:
            import cv2
            rough = cv2.resize(rough, (metal.shape[1], metal.shape[0]))
        mr = np.stack([np.zeros_like(rough), rough, metal], axis=2)
        kw["metallicRoughnessTexture"] = _texture(_u8(mr), ref.wrap)
        kw["metallicFactor"], kw["roughnessFactor"] = 1.0, 1.0
    else:
        kw["metallicFactor"], kw["roughnessFactor"] = float(surface.metallic), float(surface.roughness)
    if surface.normal is not None:  # pyrender decodes 2n - 1: upload the USD-decoded vectors re-encoded
        n = surface.normal.texels[..., :3]
        n = n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-6)
        kw["normalTexture"] = _texture(_u8(n * 0.5 + 0.5), surface.normal.wrap)
    if surface.occlusion is not None:
        kw["occlusionTexture"] = _texture(_u8(np.repeat(surface.occlusion.texels[..., :1], 3, axis=2)),
                                          surface.occlusion.wrap)
    return pyrender.MetallicRoughnessMaterial(**kw)


def _untextured(surface: Surface) -> Surface:
    """Without texture coordinates a texture cannot be placed: use each texture's mean value."""
    import dataclasses
    mean = lambda x, n: (x.texels[..., :n].reshape(-1, n).mean(0) if n > 1 else float(x.texels[..., 0].mean())) \
        if isinstance(x, Texture) else x  # noqa: E731
    return dataclasses.replace(surface, base_color=mean(surface.base_color, 3), metallic=mean(surface.metallic, 1),
                               roughness=mean(surface.roughness, 1), normal=None, occlusion=None)


def _add_mesh(scene: pyrender.Scene, mesh: DrawMesh) -> None:
    surface = mesh.surface if mesh.uvs is not None else _untextured(mesh.surface)
    used = np.unique(mesh.triangles)
    remap = np.full(len(mesh.positions), -1, np.int64)
    remap[used] = np.arange(len(used))
    attrs = {"positions": mesh.positions[used], "normals": mesh.normals[used],
             "indices": remap[mesh.triangles].astype(np.uint32)}
    if mesh.uvs is not None:
        attrs["texcoord_0"] = mesh.uvs[used]
    if mesh.colors is not None:
        attrs["color_0"] = mesh.colors[used][:, :3]
    primitive = pyrender.Primitive(material=_material(surface), mode=4,  # GL_TRIANGLES
                                   poses=np.stack(mesh.poses) if len(mesh.poses) > 1 else None, **attrs)
    pose = mesh.poses[0] if len(mesh.poses) == 1 else np.eye(4)
    scene.add(pyrender.Mesh([primitive]), pose=pose)


def _bounds(meshes: list[DrawMesh]):
    pts = []
    for m in meshes:
        p = m.positions[np.unique(m.triangles)]
        h = np.concatenate([p, np.ones((len(p), 1), np.float32)], axis=1)
        for pose in m.poses:
            pts.append((h @ pose.T)[:, :3])
    pts = np.concatenate(pts)
    return pts.min(axis=0), pts.max(axis=0)


def _camera(stage: Usd.Stage, camera_path: str | None, lo, hi):
    centre, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    if camera_path:
        prim = stage.GetPrimAtPath(camera_path)
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise ThumbnailError(f"{camera_path}: no Camera prim at that path")
        gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default())
        yfov = 2 * np.arctan(gf.verticalAperture / (2 * gf.focalLength))
        up = z_up_to_y_up() if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(4)
        pose = up @ _matrix(UsdGeom.XformCache().GetLocalToWorldTransform(prim))
        near, far = gf.clippingRange.min, gf.clippingRange.max
        return pyrender.PerspectiveCamera(yfov=float(yfov), znear=max(near, 1e-4), zfar=far, aspectRatio=1.0), pose
    yfov = np.radians(35.0)
    direction = np.array([1.0, 0.75, 1.2])
    direction /= np.linalg.norm(direction)
    distance = radius / np.sin(yfov / 2) * 1.05
    eye = centre + direction * distance
    return (pyrender.PerspectiveCamera(yfov=yfov, znear=distance / 100, zfar=distance + radius * 4, aspectRatio=1.0),
            _look_at(eye, centre))


def _look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    forward = (eye - target) / np.linalg.norm(eye - target)  # the camera looks down -Z
    right = np.cross(up, forward)
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0, 0])
    true_up = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, forward, eye
    return pose


def _add_default_rig(scene: pyrender.Scene, camera_pose: np.ndarray) -> None:
    """Key, fill and rim directional lights placed relative to the camera."""
    for yaw, pitch, intensity in ((-35, -40, 3.0), (50, -15, 1.2), (170, -30, 1.5)):
        rot = _rotation_y(np.radians(yaw)) @ _rotation_x(np.radians(pitch))
        pose = camera_pose.copy()
        pose[:3, :3] = camera_pose[:3, :3] @ rot[:3, :3]
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=intensity), pose=pose)


def _add_usd_lights(scene: pyrender.Scene, stage: Usd.Stage) -> bool:
    """The scene's distant, sphere and rect lights, approximated; False when it has none."""
    xforms = UsdGeom.XformCache()
    up = z_up_to_y_up() if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(4)
    found = False
    for prim in stage.Traverse():
        light = None
        if prim.IsA(UsdLux.DistantLight):
            api = UsdLux.DistantLight(prim)
            light = pyrender.DirectionalLight
        elif prim.IsA(UsdLux.SphereLight) or prim.IsA(UsdLux.RectLight) or prim.IsA(UsdLux.DiskLight):
            api = UsdLux.LightAPI(prim)
            light = pyrender.PointLight
        if light is None:
            continue
        lux = UsdLux.LightAPI(prim)
        intensity = float(lux.GetIntensityAttr().Get() or 1.0) * 2.0 ** float(lux.GetExposureAttr().Get() or 0.0)
        colour = np.asarray(lux.GetColorAttr().Get() or (1, 1, 1), float)
        pose = up @ _matrix(xforms.GetLocalToWorldTransform(prim))
        strength = min(intensity, 50.0) / (1.0 if light is pyrender.DirectionalLight else 0.05)
        scene.add(light(color=colour, intensity=strength / 10.0 if light is pyrender.PointLight else min(intensity, 10.0)),
                  pose=pose)
        found = api is not None or found
    return found


def _rotation_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _rotation_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


# --- files and registration -----------------------------------------------------------------
def write_thumbnail(scene: str | Path, out: str | Path, size: int = 512, camera: str | None = None) -> Path:
    from ..usd.scene import open_stage_quietly
    stage = open_stage_quietly(str(scene))
    return write_image(out, render_stage(stage, size, camera).image)


def register_thumbnail(root_layer_path: str | Path, image: str | Path) -> None:
    """Author AssetPreviewsAPI's default thumbnail on the default prim, in this layer only."""
    layer = Sdf.Layer.FindOrOpen(str(root_layer_path))
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadNone)
    stage.SetEditTarget(Usd.EditTarget(layer))
    prim = stage.GetDefaultPrim()
    if not prim:
        raise ThumbnailError(f"{root_layer_path}: no default prim to register the thumbnail on")
    rel = os.path.relpath(Path(image).resolve(), Path(root_layer_path).resolve().parent)
    previews = UsdMedia.AssetPreviewsAPI.Apply(prim)
    previews.SetDefaultThumbnails(UsdMedia.AssetPreviewsAPI.Thumbnails(Sdf.AssetPath(f"./{rel}")))
    tmp = temp_path(root_layer_path)
    layer.Export(str(tmp))
    sync_file(tmp)
    os.replace(tmp, root_layer_path)
    layer.Reload()


def has_registered_thumbnail(root_layer_path: str | Path) -> bool:
    """Whether the layer file, as on disk now, gives its default prim a default thumbnail."""
    layer = Sdf.Layer.OpenAsAnonymous(str(root_layer_path))
    prim = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim)) \
        if layer and layer.defaultPrim else None
    return bool(prim) and "thumbnails" in dict(prim.assetInfo).get("previews", {})


def thumbnail_for_output(output, size: int = 512, camera: str | None = None) -> Path:
    """Render the composed output and register the picture in its root layer (never the source)."""
    image = Path(output.root_layer).with_name("thumbnail.png")
    write_thumbnail(output.root_layer, image, size, camera)
    register_thumbnail(output.root_layer, image)
    return image


__all__ = ["render_stage", "write_thumbnail", "register_thumbnail", "has_registered_thumbnail", "thumbnail_for_output",
           "Gf"]
