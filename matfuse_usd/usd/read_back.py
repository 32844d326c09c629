"""Generated materials read back from an output: their maps in MatFuse's own convention (specular
workflow, OpenGL normals) whatever delivery wrote them, and what made them."""

from __future__ import annotations

from dataclasses import dataclass

from pxr import Sdf, Usd, UsdShade

from ..maps import DIELECTRIC_F0, MaterialMaps, linear_to_srgb, srgb_to_linear
from ..textures import read_image

# UsdPreviewSurface input -> texture name
_INPUTS = {"diffuseColor": "diffuse", "normal": "normal", "roughness": "roughness", "specularColor": "specular",
           "metallic": "metallic"}


@dataclass
class GeneratedMaps:
    material: UsdShade.Material
    provenance: dict  # customData["matfuse"]
    maps: MaterialMaps
    files: dict[str, str]  # texture name -> resolved path


def generated_materials(stage: Usd.Stage) -> list[GeneratedMaps]:
    """Every Material with customData["matfuse"] whose UsdPreviewSurface reads a full set of textures."""
    found = []
    for prim in stage.Traverse():
        provenance = prim.GetCustomDataByKey("matfuse") if prim.IsA(UsdShade.Material) else None
        if provenance:
            material = UsdShade.Material(prim)
            read = read_material_maps(material)
            if read is not None:
                found.append(GeneratedMaps(material, dict(provenance), *read))
    return found


def read_material_maps(material: UsdShade.Material) -> tuple[MaterialMaps, dict[str, str]] | None:
    """(maps, files), or None when the surface lacks a texture for one of its workflow's inputs.

    A metallic-workflow material is turned back into specular maps (diffuse = base (1 - m),
    F0 = lerp(0.04, base, m) in linear); that is not the exact inverse of the per-texel conversion
    that wrote it, so such maps are close to, not equal to, the generated ones. DirectX normals
    (the texture's scale flips y) are flipped back."""
    shader = material.ComputeSurfaceSource()[0]
    if not shader:
        return None
    files, flip_y = {}, False
    for name, texture_name in _INPUTS.items():
        inp = shader.GetInput(name)
        for source in (inp.GetConnectedSources()[0] if inp else []):
            texture = UsdShade.Shader(source.source.GetPrim())
            asset = texture.GetInput("file").Get() if texture.GetInput("file") else None
            if isinstance(asset, Sdf.AssetPath) and asset.resolvedPath:
                files[texture_name] = asset.resolvedPath
                scale = texture.GetInput("scale").Get() if texture.GetInput("scale") else None
                flip_y |= texture_name == "normal" and scale is not None and scale[1] < 0
    specular_workflow = (shader.GetInput("useSpecularWorkflow").Get() if shader.GetInput("useSpecularWorkflow") else 0) == 1
    needed = ("diffuse", "normal", "roughness", "specular") if specular_workflow else ("diffuse", "normal", "roughness",
                                                                                      "metallic")
    if not set(needed) <= set(files):
        return None
    images = {name: read_image(files[name]) for name in needed}
    normal = images["normal"][..., :3].copy()
    if flip_y:
        normal[..., 1] = 1 - normal[..., 1]
    if specular_workflow:
        maps = MaterialMaps(diffuse=images["diffuse"][..., :3], normal=normal, roughness=images["roughness"][..., :1],
                            specular=images["specular"][..., :3])
    else:
        base, metallic = srgb_to_linear(images["diffuse"][..., :3]), images["metallic"][..., :1]
        maps = MaterialMaps(diffuse=linear_to_srgb(base * (1 - metallic)), normal=normal,
                            roughness=images["roughness"][..., :1],
                            specular=linear_to_srgb(DIELECTRIC_F0 * (1 - metallic) + base * metallic))
        files["basecolor"] = files.pop("diffuse")
    return maps, files


def is_tileable(material: UsdShade.Material) -> bool:
    """Whether its textures repeat (wrapS of the diffuse or base colour reader)."""
    for prim in material.GetPrim().GetChildren():
        shader = UsdShade.Shader(prim)
        if shader.GetIdAttr().Get() == "UsdUVTexture" and shader.GetInput("wrapS"):
            return shader.GetInput("wrapS").Get() == "repeat"
    return True
