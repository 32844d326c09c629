"""Scene thumbnails with pyrender over OSMesa, registered with `UsdMedia.AssetPreviewsAPI`."""

from __future__ import annotations

import atexit
import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

from ..imaging_libraries import cv2
from ..maps import linear_to_srgb
from ..textures import replacing, write_image
from ..usd.output import thumbnail_name
from ..usd.scene import open_stage_quietly
from .exposure import BRACKET, merge, metered_ev, to_display
from .geometry import DrawMesh, column_matrix, merge_static, stage_meshes, z_up_to_y_up
from .gl import pyrender
from .lights import SceneLight, usd_lights
from .registration import ThumbnailError, register_thumbnail
from .renderer_process import render_started
from .shading import Surface, Texture

log = logging.getLogger(__name__)
MAX_SIZE = 4096
BACKGROUND = (0.22, 0.23, 0.25)
_GL_WRAP = {"repeat": 10497, "clamp": 33071, "mirror": 33648}  # GL_REPEAT, GL_CLAMP_TO_EDGE, GL_MIRRORED_REPEAT


@dataclass
class Frame:
    image: np.ndarray  # (size, size, 3) float32 sRGB, tone-mapped
    camera_pose: np.ndarray  # (4, 4) camera to world (Y up)
    yfov: float
    warnings: list[str]
    linear: np.ndarray | None = None  # (size, size, 3) exposed linear HDR, before the tone curve
    exposure: float = 0.0  # EV applied to the lights as authored

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3), Y up -> pixel (x, y) positions (N, 2), row 0 at the top."""
        h = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.linalg.inv(self.camera_pose).T
        f = 1.0 / np.tan(self.yfov / 2)
        size = self.image.shape[0]
        x = (h[:, 0] / -h[:, 2]) * f
        y = (h[:, 1] / -h[:, 2]) * f
        return np.stack([(x + 1) / 2 * size, (1 - y) / 2 * size], axis=1)


def render_stage(stage: Usd.Stage, size: int = 512, camera: str | None = None, max_size: int = MAX_SIZE,
                 exposure: float | None = None, azimuth: float = 0.0, keep_context: bool = False) -> Frame:
    """Render the composed stage in linear HDR, expose it (metered: the median foreground luminance
    to mid-grey, plus an authored camera `exposure`; or `exposure` EV given) and tone-map it.
    `azimuth` (degrees) turns the automatic view about the vertical through the scene's centre.
    Warnings (unsupported shaders, unreadable textures) are logged and kept. The GL context is
    released afterwards unless `keep_context` (more views of the same scene follow): Mesa keeps
    what a scene's buffers used for the context's life, ~40 MB a Teapot, which grew a long-lived
    process (batch, a DCC, the asset sweep) by gigabytes."""
    try:
        return _render_stage(stage, size, camera, max_size, exposure, azimuth)
    finally:
        if not keep_context:
            _release_renderers()


def _render_stage(stage, size, camera, max_size, exposure, azimuth) -> Frame:
    if not 16 <= size <= max_size:
        raise ThumbnailError(f"--size {size} is outside 16..{max_size}")
    meshes, warnings = stage_meshes(stage)
    meshes, merge_warnings = merge_static(meshes)
    warnings += merge_warnings
    for w in warnings:
        log.warning("%s", w)
    if not meshes:
        raise ThumbnailError(f"{stage.GetRootLayer().identifier}: no renderable geometry")
    scene = pyrender.Scene(bg_color=(0.0, 0.0, 0.0, 0.0), ambient_light=(0.0, 0.0, 0.0))
    for mesh in meshes:
        _add_mesh(scene, mesh)
    lo, hi = _bounds(meshes)
    cam, pose, camera_ev = _camera(stage, camera, lo, hi, azimuth)
    scene.add(cam, pose=pose)
    shot = _Exposures(scene, usd_lights(stage) or _default_rig(pose))
    ev = exposure if exposure is not None else shot.meter(size) + camera_ev
    (bright, covered), (dim, _) = shot(size, 2.0 ** ev), shot(size, 2.0 ** ev / BRACKET)
    linear = merge(bright, dim)
    alpha = covered[..., None].astype(np.float32)
    if shot.see_through:  # where a blended surface lets the clear colour through, the background shows
        over_white, _ = shot(size, 2.0 ** ev, clear=1.0)
        seen = 1 - (over_white.astype(np.float32) - bright.astype(np.float32)).mean(axis=2, keepdims=True) / 255
        alpha = alpha * np.clip(seen, 0, 1)
    image = to_display(linear, alpha, BACKGROUND)
    return Frame(image, pose, float(cam.yfov), warnings, linear, float(ev))


class _Exposures:
    """Renders of one scene with every light (and emission) scaled by a factor: the exposure."""

    def __init__(self, scene: pyrender.Scene, lights: list[SceneLight]):
        self.scene, self.ambient = scene, np.zeros(3, np.float32)
        self.lights = []  # (pyrender light, its intensity at scale 1)
        for light in lights:
            if light.kind == "ambient":
                self.ambient += light.colour * light.intensity
                continue
            if light.kind == "directional":
                node = pyrender.DirectionalLight(color=light.colour, intensity=light.intensity)
            elif light.kind == "point":
                node = pyrender.PointLight(color=light.colour, intensity=light.intensity)
            else:  # one-sided area lights: a hemisphere's cone
                node = pyrender.SpotLight(color=light.colour, intensity=light.intensity, innerConeAngle=np.pi / 4,
                                          outerConeAngle=np.pi / 2)
            scene.add(node, pose=light.pose)
            self.lights.append((node, light.intensity))
        # pyrender adds emissiveFactor^2 (times the texture): factors are the square roots of radiances
        self.emissive = [(p.material, np.asarray(p.material.emissiveFactor, np.float32) ** 2)
                         for m in scene.meshes for p in m.primitives]
        self.see_through = any(p.material.alphaMode == "BLEND" for m in scene.meshes for p in m.primitives)

    def __call__(self, size: int, scale: float, clear: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(size, size, 3) uint8 gamma-2.2 colour over a `clear` grey, and (size, size) where
        geometry is (OSMesa reads back no alpha: coverage is the depth buffer's)."""
        self.scene.bg_color = np.array([clear, clear, clear, 0.0])
        for node, intensity in self.lights:
            node.intensity = intensity * scale
        self.scene.ambient_light = self.ambient * scale
        for material, radiance in self.emissive:
            material.emissiveFactor = np.sqrt(radiance * scale)
        colour, depth = offscreen_renderer(size).render(self.scene, flags=pyrender.RenderFlags.SHADOWS_DIRECTIONAL)
        return colour, depth > 0

    def meter(self, size: int) -> float:
        """The EV that keys the median foreground luminance to mid-grey (renders of the frame's
        size: pyrender binds a scene's meshes to one GL context)."""
        ev = 0.0
        for _ in range(4):
            bright, covered = self(size, 2.0 ** ev)
            linear = merge(bright, self(size, 2.0 ** ev / BRACKET)[0])
            step = metered_ev(linear, covered)
            if step is None:  # black: more light, unless there is none at all
                if not self.lights and not self.ambient.any() and not any(e.any() for _, e in self.emissive):
                    return 0.0
                step = 8.0
            ev += step
            if abs(step) < 4:  # the key was inside the bracket: measured, not clipped
                break
        return ev


_RENDERERS: dict[int, pyrender.OffscreenRenderer] = {}


def offscreen_renderer(size: int) -> pyrender.OffscreenRenderer:
    """One GL context per size, kept while one scene renders (metering, brackets, views): creating
    one costs more than a frame (~0.1 s)."""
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


def pyrender_material(surface: Surface) -> pyrender.MetallicRoughnessMaterial:
    opacity = surface.opacity
    see_through = isinstance(opacity, Texture) or opacity < 0.999
    # pyrender blends but has no alpha test: a cut-out (opacityThreshold) is blended with its
    # opacity made 0 or 1 at the threshold
    kw = {"alphaMode": "BLEND" if see_through else "OPAQUE", "doubleSided": True}
    if surface.opacity_threshold > 0:
        opacity = (Texture((opacity.texels >= surface.opacity_threshold).astype(np.float32), opacity.wrap)
                   if isinstance(opacity, Texture) else float(opacity >= surface.opacity_threshold))
    if isinstance(surface.base_color, Texture) or isinstance(opacity, Texture):  # pyrender decodes sRGB itself
        colour = _texels(surface.base_color, opacity, 3)
        alpha = _texels(opacity, surface.base_color, 1)
        wrap = (surface.base_color if isinstance(surface.base_color, Texture) else opacity).wrap
        kw["baseColorTexture"] = _texture(_u8(np.concatenate([linear_to_srgb(colour), alpha], axis=2)), wrap)
        kw["baseColorFactor"] = [1.0, 1.0, 1.0, 1.0]
    else:
        kw["baseColorFactor"] = [*np.asarray(surface.base_color, float).tolist()[:3], float(opacity)]
    if isinstance(surface.emissive, Texture):
        kw["emissiveTexture"] = _texture(_u8(linear_to_srgb(surface.emissive.texels[..., :3])), surface.emissive.wrap)
        kw["emissiveFactor"] = [1.0, 1.0, 1.0]
    else:  # pyrender adds the factor squared
        kw["emissiveFactor"] = np.sqrt(np.maximum(np.asarray(surface.emissive, float), 0)).tolist()
    textured_mr = isinstance(surface.metallic, Texture) or isinstance(surface.roughness, Texture)
    if textured_mr:  # glTF layout: roughness in G, metallic in B
        ref = surface.metallic if isinstance(surface.metallic, Texture) else surface.roughness
        h, w = ref.texels.shape[:2]
        grid = lambda x: x.texels[..., 0] if isinstance(x, Texture) else np.full((h, w), float(x))  # noqa: E731
        rough, metal = grid(surface.roughness), grid(surface.metallic)
        if rough.shape != metal.shape:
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


def _texels(value, other, channels: int) -> np.ndarray:
    """(H, W, channels) texels of `value` (a Texture or a constant) at `other`'s size when it is
    the texture of the two."""
    if isinstance(value, Texture):
        texels = value.texels[..., :channels]
        if isinstance(other, Texture) and other.texels.shape[:2] != texels.shape[:2]:
            h, w = other.texels.shape[:2]
            texels = cv2.resize(texels, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, -1)[..., :channels]
        return texels
    h, w = other.texels.shape[:2]
    return np.broadcast_to(np.resize(np.asarray(value, np.float32), channels), (h, w, channels))


def _untextured(surface: Surface) -> Surface:
    """Without texture coordinates a texture cannot be placed: use each texture's mean value."""
    mean = lambda x, n: (x.texels[..., :n].reshape(-1, n).mean(0) if n > 1 else float(x.texels[..., 0].mean())) \
        if isinstance(x, Texture) else x  # noqa: E731
    return dataclasses.replace(surface, base_color=mean(surface.base_color, 3), metallic=mean(surface.metallic, 1),
                               roughness=mean(surface.roughness, 1), normal=None, occlusion=None,
                               opacity=mean(surface.opacity, 1), emissive=mean(surface.emissive, 3))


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
    primitive = pyrender.Primitive(material=pyrender_material(surface), mode=4,  # GL_TRIANGLES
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


def _camera(stage: Usd.Stage, camera_path: str | None, lo, hi, azimuth: float = 0.0):
    centre, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    if camera_path:
        prim = stage.GetPrimAtPath(camera_path)
        if not prim or not prim.IsA(UsdGeom.Camera):
            raise ThumbnailError(f"{camera_path}: no Camera prim at that path")
        gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default())
        yfov = 2 * np.arctan(gf.verticalAperture / (2 * gf.focalLength))
        up = z_up_to_y_up() if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(4)
        pose = up @ column_matrix(UsdGeom.XformCache().GetLocalToWorldTransform(prim))
        near, far = gf.clippingRange.min, gf.clippingRange.max
        camera_ev = float(UsdGeom.Camera(prim).GetExposureAttr().Get() or 0.0)
        return (pyrender.PerspectiveCamera(yfov=float(yfov), znear=max(near, 1e-4), zfar=far, aspectRatio=1.0), pose,
                camera_ev)
    yfov = np.radians(35.0)
    direction = (_rotation_y(np.radians(azimuth))[:3, :3] @ np.array([1.0, 0.75, 1.2]))
    direction /= np.linalg.norm(direction)
    distance = radius / np.sin(yfov / 2) * 1.05
    eye = centre + direction * distance
    return (pyrender.PerspectiveCamera(yfov=yfov, znear=distance / 100, zfar=distance + radius * 4, aspectRatio=1.0),
            look_at(eye, centre), 0.0)


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    forward = (eye - target) / np.linalg.norm(eye - target)  # the camera looks down -Z
    right = np.cross(up, forward)
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0, 0])
    true_up = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, forward, eye
    return pose


def _default_rig(camera_pose: np.ndarray) -> list[SceneLight]:
    """Key, fill and rim directional lights placed relative to the camera, and a little ambient
    (so faces away from all three are not black), for stages without lights."""
    rig = [SceneLight("ambient", np.ones(3, np.float32), 0.15, np.eye(4))]
    for yaw, pitch, intensity in ((-35, -40, 3.0), (50, -15, 1.2), (170, -30, 1.5)):
        rot = _rotation_y(np.radians(yaw)) @ _rotation_x(np.radians(pitch))
        pose = camera_pose.copy()
        pose[:3, :3] = camera_pose[:3, :3] @ rot[:3, :3]
        rig.append(SceneLight("directional", np.ones(3, np.float32), intensity, pose))
    return rig


def _rotation_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def _rotation_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


# --- files and registration -----------------------------------------------------------------
def write_thumbnail(scene: str | Path, out: str | Path, size: int = 512, camera: str | None = None,
                    exposure: float | None = None) -> Path:
    stage = open_stage_quietly(str(scene))
    return write_image(out, render_stage(stage, size, camera, exposure=exposure).image)


def write_turntable(scene: str | Path, out: str | Path, frames: int, size: int = 256,
                    exposure: float | None = None) -> Path:
    """`frames` views around the scene, at one exposure (the first view's, metered, unless given):
    an animated GIF when `out` ends in .gif, else a strip of the views side by side."""
    from PIL import Image  # Pillow writes the GIF: only for a turntable

    if not 1 <= frames <= 360:
        raise ThumbnailError(f"--turntable {frames} is outside 1..360")
    stage = open_stage_quietly(str(scene))
    first = render_stage(stage, size, exposure=exposure, keep_context=frames > 1)
    views = [first.image] + [render_stage(stage, size, exposure=first.exposure, azimuth=360.0 * i / frames,
                                          keep_context=i < frames - 1).image for i in range(1, frames)]
    if str(out).lower().endswith(".gif"):
        images = [Image.fromarray(_u8(v)) for v in views]
        with replacing(out) as tmp:
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=120, loop=0)
        return Path(out)
    return write_image(out, np.concatenate(views, axis=1))


def thumbnail_for_output(output, size: int = 512, camera: str | None = None) -> Path:
    """Render the composed output and register the picture in its root layer (never the source):
    OUT/<stem>_thumbnail.png."""
    root = Path(output.root_layer)
    image = root.with_name(thumbnail_name(root.stem))
    if camera is not None or not render_started(root, image, size):  # a renderer process started early, or here
        write_thumbnail(root, image, size, camera)
    register_thumbnail(root, image)
    return image


__all__ = ["render_stage", "write_thumbnail", "register_thumbnail", "thumbnail_for_output", "ThumbnailError", "Gf"]
