"""The stage's UsdLux lights as the thumbnailer draws them: kind, pose, linear colour and intensity.

Each light's radiance is `intensity * 2^exposure * color` (times the colour of `colorTemperature`
when `enableColorTemperature` is on), with USD's defaults where nothing is authored; invisible
lights add nothing. pyrender has directional, point and spot lights, so:
- DistantLight: directional, irradiance = radiance (as Storm's simple lighting); `angle` ignored.
- SphereLight: a point light of radiant intensity radiance * pi r^2 (a sphere's projected area),
  or radiance / 4 with `normalize` (its power then independent of its size).
- RectLight / DiskLight: one-sided, so spot lights with a 90-degree cone, 2 x 2 samples over a
  rectangle's area (one for a disk), radiance * area in all (radiance with `normalize`).
- DomeLight: uniform ambient radiance (its texture's mean colour when it has a readable one).
Absolute levels matter little: the exposure is metered afterwards (see `exposure.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from ..maps import srgb_to_linear
from ..textures import TextureError, read_image
from .geometry import column_matrix, z_up_to_y_up


@dataclass
class SceneLight:
    kind: str  # "directional", "point", "spot" or "ambient"
    colour: np.ndarray  # (3,) linear
    intensity: float
    pose: np.ndarray  # (4, 4) world, Y up; lights shine down their -Z


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB of a black body at `kelvin`, luminance 1: Planck's law integrated against the
    CIE 1931 colour matching functions in the analytic fit of Wyman, Sloan and Shirley (2013),
    "Simple Analytic Approximations to the CIE XYZ Color Matching Functions"."""
    nm = np.arange(380.0, 781.0, 5.0)

    def g(x, mu, s1, s2):
        return np.exp(-0.5 * ((x - mu) / np.where(x < mu, s1, s2)) ** 2)
    xbar = 1.056 * g(nm, 599.8, 37.9, 31.0) + 0.362 * g(nm, 442.0, 16.0, 26.7) - 0.065 * g(nm, 501.1, 20.4, 26.2)
    ybar = 0.821 * g(nm, 568.8, 46.9, 40.5) + 0.286 * g(nm, 530.9, 16.3, 31.1)
    zbar = 1.217 * g(nm, 437.0, 11.8, 36.0) + 0.681 * g(nm, 459.0, 26.0, 13.8)
    metres = nm * 1e-9
    planck = 1.0 / (metres ** 5 * (np.exp(1.4387769e-2 / (metres * float(np.clip(kelvin, 1000, 40000)))) - 1))
    xyz = np.array([(planck * xbar).sum(), (planck * ybar).sum(), (planck * zbar).sum()])
    to_srgb = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
    rgb = np.maximum(to_srgb @ (xyz / xyz[1]), 0)
    return (rgb / (rgb @ [0.2126, 0.7152, 0.0722])).astype(np.float32)


def _radiance(light: UsdLux.LightAPI) -> tuple[np.ndarray, float]:
    """(colour, intensity): intensity * 2^exposure, the colour times its temperature's."""
    def get(attr, default):
        value = attr.Get() if attr else None
        return default if value is None else value
    colour = np.asarray(get(light.GetColorAttr(), (1.0, 1.0, 1.0)), np.float32)
    if get(light.GetEnableColorTemperatureAttr(), False):
        colour = colour * blackbody_rgb(float(get(light.GetColorTemperatureAttr(), 6500.0)))
    return colour, float(get(light.GetIntensityAttr(), 1.0)) * 2.0 ** float(get(light.GetExposureAttr(), 0.0))


def usd_lights(stage: Usd.Stage, time=Usd.TimeCode.Default()) -> list[SceneLight]:
    xforms = UsdGeom.XformCache(time)
    up = z_up_to_y_up() if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(4)
    lights = []
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI) and not prim.IsA(UsdLux.BoundableLightBase) \
                and not prim.IsA(UsdLux.NonboundableLightBase):
            continue
        if UsdGeom.Imageable(prim).ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            continue
        api = UsdLux.LightAPI(prim)
        colour, radiance = _radiance(api)
        normalize = bool(api.GetNormalizeAttr().Get()) if api.GetNormalizeAttr() else False
        pose = up @ column_matrix(xforms.GetLocalToWorldTransform(prim))
        if prim.IsA(UsdLux.DistantLight):
            lights.append(SceneLight("directional", colour, radiance, pose))
        elif prim.IsA(UsdLux.SphereLight):
            r = float(UsdLux.SphereLight(prim).GetRadiusAttr().Get() or 0.5)
            lights.append(SceneLight("point", colour, radiance / 4 if normalize else radiance * np.pi * r * r, pose))
        elif prim.IsA(UsdLux.RectLight):
            rect = UsdLux.RectLight(prim)
            w, h = float(rect.GetWidthAttr().Get() or 1.0), float(rect.GetHeightAttr().Get() or 1.0)
            total = radiance if normalize else radiance * w * h
            for dx in (-w / 4, w / 4):
                for dy in (-h / 4, h / 4):
                    offset = np.eye(4)
                    offset[:3, 3] = (dx, dy, 0)
                    lights.append(SceneLight("spot", colour, total / 4, pose @ offset))
        elif prim.IsA(UsdLux.DiskLight):
            r = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get() or 0.5)
            lights.append(SceneLight("spot", colour, radiance if normalize else radiance * np.pi * r * r, pose))
        elif prim.IsA(UsdLux.DomeLight):
            lights.append(SceneLight("ambient", colour * _dome_texture_mean(UsdLux.DomeLight(prim)), radiance, pose))
    return lights


def _dome_texture_mean(dome: UsdLux.DomeLight) -> np.ndarray:
    asset = dome.GetTextureFileAttr().Get() if dome.GetTextureFileAttr() else None
    path = getattr(asset, "resolvedPath", "")
    if not path:
        return np.ones(3, np.float32)
    try:
        image = read_image(path)[..., :3]
    except TextureError:
        return np.ones(3, np.float32)
    linear = image if path.lower().endswith((".exr", ".hdr")) else srgb_to_linear(image)
    return linear.reshape(-1, 3).mean(0).astype(np.float32)
