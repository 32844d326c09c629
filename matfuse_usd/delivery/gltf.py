"""glTF 2.0 binary files (.glb): the output scene's meshes with its materials, or each generated
material alone on a unit quad (for asset libraries).

Generated materials go in as glTF's metallic-roughness PBR, converted per texel from MatFuse's
specular maps (`MaterialMaps.to_metallic_roughness`): base colour, an ORM texture (R occlusion,
1 here since MatFuse makes none, G roughness, B metallic), the normal map (OpenGL convention, as
glTF requires) and `KHR_materials_specular` carrying the dielectric F0 colour. Textures are PNG,
embedded. Other materials go in as constant factors of their UsdPreviewSurface values. Positions
are in metres (the stage's metersPerUnit), Y up (a Z-up stage is rotated); instanced meshes share
one glTF mesh; texture coordinates are flipped to glTF's top-left origin.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pygltflib as gl
from pxr import UsdGeom

from ..imaging_libraries import cv2
from ..maps import DIELECTRIC_F0, MaterialMaps, linear_to_srgb, srgb_to_linear
from ..preview.geometry import stage_meshes
from ..textures import replacing

GENERATOR = "matfuse_usd"  # asset.generator of every .glb this package writes: what it may replace
_REPEAT, _CLAMP = 10497, 33071
_LINEAR, _LINEAR_MIPMAP_LINEAR = 9729, 9987


def is_our_glb(path: str | os.PathLike) -> bool:
    """Whether a file is a regular file holding a .glb this package wrote (its asset.generator)."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    with open(path, "rb") as f:
        header = f.read(20)  # magic, version, length; then the JSON chunk's length and type
        if len(header) < 20 or header[:4] != b"glTF" or header[16:20] != b"JSON":
            return False
        length = struct.unpack("<I", header[12:16])[0]
        try:
            info = json.loads(f.read(min(length, 1 << 26)))
        except ValueError:
            return False
    return isinstance(info, dict) and isinstance(info.get("asset"), dict) and info["asset"].get("generator") == GENERATOR


class _Builder:
    """Accumulates one .glb: a binary blob, its views and accessors, and the glTF objects."""

    def __init__(self):
        self.gltf = gl.GLTF2(asset=gl.Asset(generator=GENERATOR, version="2.0"), scene=0,
                             scenes=[gl.Scene(nodes=[])], buffers=[gl.Buffer(byteLength=0)])
        self.blob = bytearray()
        self.samplers: dict[bool, int] = {}

    def view(self, data: bytes, target: int | None = None) -> int:
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.gltf.bufferViews.append(gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data),
                                                   target=target))
        self.blob += data
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array: np.ndarray, kind: str, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        is_index = kind == gl.SCALAR
        view = self.view(array.tobytes(), gl.ELEMENT_ARRAY_BUFFER if is_index else gl.ARRAY_BUFFER)
        extra = {"min": array.min(0).tolist(), "max": array.max(0).tolist()} if bounds else {}
        self.gltf.accessors.append(gl.Accessor(bufferView=view, componentType=gl.UNSIGNED_INT if is_index else gl.FLOAT,
                                               count=len(array), type=kind, **extra))
        return len(self.gltf.accessors) - 1

    def texture(self, pixels: np.ndarray, tileable: bool) -> int:
        """An embedded PNG of (H, W, C) values in [0, 1], 8 bits."""
        image = np.clip(np.round(np.asarray(pixels, np.float32) * 255), 0, 255).astype(np.uint8)
        image = image if image.shape[2] == 1 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise ValueError("cannot encode a glTF texture as PNG")
        self.gltf.images.append(gl.Image(bufferView=self.view(png.tobytes()), mimeType="image/png"))
        if tileable not in self.samplers:
            wrap = _REPEAT if tileable else _CLAMP
            self.gltf.samplers.append(gl.Sampler(magFilter=_LINEAR, minFilter=_LINEAR_MIPMAP_LINEAR, wrapS=wrap,
                                                 wrapT=wrap))
            self.samplers[tileable] = len(self.gltf.samplers) - 1
        self.gltf.textures.append(gl.Texture(source=len(self.gltf.images) - 1, sampler=self.samplers[tileable]))
        return len(self.gltf.textures) - 1

    def generated_material(self, name: str, maps: MaterialMaps, tileable: bool) -> int:
        base, metallic, roughness = maps.to_metallic_roughness()
        orm = np.concatenate([np.ones_like(roughness), roughness, metallic], axis=2)
        # KHR_materials_specular: dielectric F0 = 0.04 * specularColorFactor * texture (linear); the
        # factor carries the scale, the texture (sRGB) the colour, so F0 above 0.04 survives.
        tint = srgb_to_linear(maps.specular) / DIELECTRIC_F0 * (1 - metallic) + metallic  # metals: unused
        factor = max(float(tint.max()), 1e-6)
        material = gl.Material(
            name=name,
            pbrMetallicRoughness=gl.PbrMetallicRoughness(
                baseColorTexture=gl.TextureInfo(index=self.texture(base, tileable)),
                metallicRoughnessTexture=gl.TextureInfo(index=self.texture(orm, tileable)),
                metallicFactor=1.0, roughnessFactor=1.0),
            normalTexture=gl.NormalMaterialTexture(index=self.texture(maps.normal, tileable)),
            extensions={"KHR_materials_specular": {
                "specularColorFactor": [factor] * 3,
                "specularColorTexture": {"index": self.texture(linear_to_srgb(tint / factor), tileable)}}})
        if "KHR_materials_specular" not in self.gltf.extensionsUsed:
            self.gltf.extensionsUsed.append("KHR_materials_specular")
        self.gltf.materials.append(material)
        return len(self.gltf.materials) - 1

    def constant_material(self, name: str, surface) -> int:
        """A source material by its UsdPreviewSurface values (a texture by its mean)."""
        def mean(value, channels):
            texels = getattr(value, "texels", None)
            v = np.asarray(texels.reshape(-1, texels.shape[-1]).mean(0) if texels is not None else value, float)
            return np.resize(v, channels).tolist()
        self.gltf.materials.append(gl.Material(name=name, pbrMetallicRoughness=gl.PbrMetallicRoughness(
            baseColorFactor=[*np.clip(mean(surface.base_color, 3), 0, 1), float(np.clip(mean(surface.opacity, 1)[0], 0, 1))],
            metallicFactor=float(np.clip(mean(surface.metallic, 1)[0], 0, 1)),
            roughnessFactor=float(np.clip(mean(surface.roughness, 1)[0], 0, 1)))))
        return len(self.gltf.materials) - 1

    def mesh(self, positions, normals, uvs, triangles, material: int | None) -> int:
        attributes = gl.Attributes(POSITION=self.accessor(positions.astype(np.float32), gl.VEC3, bounds=True),
                                   NORMAL=self.accessor(normals.astype(np.float32), gl.VEC3))
        if uvs is not None:
            uvs = np.stack([uvs[:, 0], 1 - uvs[:, 1]], 1).astype(np.float32)
            attributes.TEXCOORD_0 = self.accessor(uvs, gl.VEC2)
            attributes.TANGENT = self.accessor(_tangents(positions, normals, uvs, triangles), gl.VEC4)
        primitive = gl.Primitive(attributes=attributes, material=material,
                                 indices=self.accessor(triangles.astype(np.uint32).ravel(), gl.SCALAR))
        self.gltf.meshes.append(gl.Mesh(primitives=[primitive]))
        return len(self.gltf.meshes) - 1

    def node(self, mesh: int, matrix: np.ndarray, name: str) -> None:
        identity = np.allclose(matrix, np.eye(4))  # glTF: a default matrix is left out
        self.gltf.nodes.append(gl.Node(mesh=mesh, name=name,
                                       matrix=None if identity else np.asarray(matrix, float).T.ravel().tolist()))
        self.gltf.scenes[0].nodes.append(len(self.gltf.nodes) - 1)

    def save(self, path: Path) -> Path:
        self.gltf.buffers[0].byteLength = len(self.blob)
        self.gltf.set_binary_blob(bytes(self.blob))
        path.parent.mkdir(parents=True, exist_ok=True)
        with replacing(path) as tmp:
            tmp.write_bytes(b"".join(self.gltf.save_to_bytes()))
        return path


def _tangents(positions, normals, uvs, triangles) -> np.ndarray:
    """(N, 4) per-vertex tangents along +u of glTF's coordinates, w the bitangent's sign, from the
    triangles' position and texture-coordinate edges (so viewers need not generate them)."""
    p, t = positions[triangles], uvs[triangles]  # (T, 3, 3), (T, 3, 2)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    r = np.where(np.abs(det) > 1e-12, 1.0 / np.where(det == 0, 1, det), 0.0)[:, None]
    tangent = (e1 * d2[:, 1:] - e2 * d1[:, 1:]) * r
    bitangent = (e2 * d1[:, :1] - e1 * d2[:, :1]) * r
    tan, bit = np.zeros_like(positions, np.float64), np.zeros_like(positions, np.float64)
    for corner in range(3):
        np.add.at(tan, triangles[:, corner], tangent)
        np.add.at(bit, triangles[:, corner], bitangent)
    n = normals.astype(np.float64)
    tan -= n * (n * tan).sum(1, keepdims=True)  # Gram-Schmidt against the normal
    fallback = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    tan = np.where(np.linalg.norm(tan, axis=1, keepdims=True) > 1e-8, tan, fallback)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    w = np.where((np.cross(n, tan) * bit).sum(1) < 0, -1.0, 1.0)
    return np.concatenate([tan, w[:, None]], axis=1).astype(np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(length > 1e-8, v / np.maximum(length, 1e-12), np.array([0.0, 1.0, 0.0]))


def write_scene_glb(stage, generated: dict[str, tuple[MaterialMaps, bool]], path: str | os.PathLike) -> Path:
    """`stage`'s drawable meshes (what the thumbnails draw) with their bound materials;
    `generated`: material path -> (maps, tileable) for the materials this run made."""
    meshes, _ = stage_meshes(stage)
    metres = np.diag([UsdGeom.GetStageMetersPerUnit(stage)] * 3 + [1.0])
    builder, materials = _Builder(), {}
    for draw in meshes:
        if draw.material not in materials:
            name = draw.material.rsplit("/", 1)[-1] or "default"
            materials[draw.material] = (builder.generated_material(name, *generated[draw.material])
                                        if draw.material in generated else builder.constant_material(name, draw.surface))
        used = np.unique(draw.triangles)
        remap = np.zeros(len(draw.positions), np.int64)
        remap[used] = np.arange(len(used))
        uvs = draw.uvs[used] if draw.uvs is not None else None
        if uvs is None and draw.material in generated:  # a textured material needs coordinates
            uvs = np.zeros((len(used), 2), np.float32)
        mesh = builder.mesh(draw.positions[used], _unit(draw.normals[used]), uvs, remap[draw.triangles],
                            materials[draw.material])
        for pose in draw.poses:
            builder.node(mesh, metres @ pose, draw.path.rsplit("/", 1)[-1])
    return builder.save(Path(path))


def write_material_glb(name: str, maps: MaterialMaps, tileable: bool, path: str | os.PathLike) -> Path:
    """One material on a 1 m quad facing +Z, its texture once across it."""
    builder = _Builder()
    positions = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float32)
    uvs = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    normals = np.tile(np.array([0, 0, 1], np.float32), (4, 1))
    mesh = builder.mesh(positions, normals, uvs, np.array([[0, 1, 2], [0, 2, 3]]),
                        builder.generated_material(name, maps, tileable))
    builder.node(mesh, np.eye(4), name)
    return builder.save(Path(path))
