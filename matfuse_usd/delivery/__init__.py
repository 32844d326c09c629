"""How generated maps reach a renderer: the texture files (format, size, normal convention, shading
workflow) and the deliveries written beside the USD output (MaterialX, glTF, a usdz package).

The maps themselves are the same whatever the delivery: it decides only how they are written.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import ArgumentError

WORKFLOWS = ("specular", "metallic")
NORMAL_CONVENTIONS = ("opengl", "directx")
TEXTURE_FORMATS = ("png8", "png16", "exr")
MAX_TEXTURE_SIZE = 8192


@dataclass(frozen=True)
class Delivery:
    workflow: str = "specular"  # UsdPreviewSurface: MatFuse's specular maps, or base colour + metallic
    normal_convention: str = "opengl"  # of the normal texture files: green up (USD's), or directx (green down)
    texture_format: str = "png8"
    texture_size: int | None = None  # texels a side of the written textures (a power of two); None: the maps'
    mtlx: bool = False  # a MaterialX OpenPBR network in each Material, and OUT/<stem>.mtlx
    gltf: bool = False  # OUT/<stem>.glb: the scene's meshes with the generated materials
    gltf_materials_only: bool = False  # OUT/materials/<Material>.glb: each material on a unit quad
    usdz: bool = False  # OUT/<stem>.usdz: the output (thumbnail included) packaged in one file

    def __post_init__(self):
        for name, value, allowed in (("workflow", self.workflow, WORKFLOWS),
                                     ("normal convention", self.normal_convention, NORMAL_CONVENTIONS),
                                     ("texture format", self.texture_format, TEXTURE_FORMATS)):
            if value not in allowed:
                raise ArgumentError(f"Delivery: unknown {name} {value!r} (one of {', '.join(allowed)})")
        size = self.texture_size
        if size is not None and (size < 1 or size > MAX_TEXTURE_SIZE or size & (size - 1)):
            raise ArgumentError(f"Delivery: texture size {size} is not a power of two from 1 to {MAX_TEXTURE_SIZE}")

    @property
    def texture_names(self) -> tuple[str, ...]:
        """The texture files each material gets: its workflow's, plus the metal/rough set that
        MaterialX (OpenPBR is metalness-based) and glTF read."""
        names = ["diffuse", "specular"] if self.workflow == "specular" else []
        names += ["basecolor", "metallic"] if self.workflow == "metallic" or self.mtlx or self.gltf else []
        return tuple(sorted(names + ["normal", "roughness"], key=TEXTURE_ORDER.index))

    def provenance(self) -> dict:
        """What the Material's customData records of how its textures were written."""
        info = {"workflow": self.workflow, "normalConvention": self.normal_convention,
                "textureFormat": self.texture_format}
        if self.texture_size:
            info["textureSize"] = self.texture_size
        return info

    def signature(self) -> str:
        """Everything that changes the files an output holds (for the batch's up-to-date check)."""
        return " ".join(f"{k}={v}" for k, v in asdict(self).items())


TEXTURE_ORDER = ("diffuse", "basecolor", "normal", "roughness", "specular", "metallic")
