"""Material contact sheets: per material its four maps, a flat tile under the SVBRDF renderer's
light and a sphere under pyrender, labelled with the prim and the prompt (as the paper's figures)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import trimesh
from PIL import Image, ImageDraw
from pxr import Usd, UsdShade

from ..errors import SceneError
from ..maps import MAP_NAMES, MaterialMaps, srgb_to_linear
from ..render.svbrdf import preview_lighting, render
from ..textures import find_map_files, read_maps, write_image
from ..usd.read_back import generated_materials
from ..usd.scene import open_scene
from .gl import pyrender
from .shading import Surface, Texture, TextureCache, surface_for
from .thumbnail import look_at, offscreen_renderer, pyrender_material

CELL = 160
RENDER_SIZE = 2 * CELL  # maps are downsampled to this before the flat render and the sphere
LABEL = 34


@dataclass
class SheetRow:
    label: str
    maps: MaterialMaps
    material: UsdShade.Material | None = None
    stage: Usd.Stage | None = None  # keeps the material's stage alive


def rows_from(path: str | Path) -> list[SheetRow]:
    path = Path(path)
    if path.is_dir():
        return [SheetRow(path.name, read_maps(find_map_files(path)))]
    stage = open_scene(path)
    rows = []
    for found in generated_materials(stage):
        data = found.provenance
        label = f"{data.get('prim', found.material.GetPath())}  \"{data.get('prompt', '')}\"  {data.get('model', '')}"
        rows.append(SheetRow(label, found.maps, found.material, stage))
    return rows


def _flat_tile(maps: MaterialMaps) -> np.ndarray:
    light, view, power = preview_lighting()
    packed = torch.from_numpy(maps.to_packed())[None]
    return render(packed, light, view, power, ambient=0.05)[0].permute(1, 2, 0).numpy()


def _sphere(maps: MaterialMaps, material: UsdShade.Material | None) -> np.ndarray:
    if material is not None:
        surface = surface_for(material, TextureCache())
    else:  # a bare folder: the same conversion the thumbnails use, from the maps themselves
        base, metallic, rough = maps.to_metallic_roughness()
        surface = Surface(base_color=Texture(srgb_to_linear(base)), metallic=Texture(metallic),
                          roughness=Texture(rough), normal=Texture(maps.normal * 2 - 1))
    mesh = trimesh.creation.uv_sphere(radius=1.0, count=[48, 96])
    v = mesh.vertices
    uv = np.stack([0.5 + np.arctan2(v[:, 0], v[:, 2]) / (2 * np.pi) * 2, 0.5 + np.arcsin(np.clip(v[:, 1], -1, 1)) / np.pi],
                  axis=1)  # the texture repeats twice around the equator
    prim = pyrender.Primitive(positions=v.astype(np.float32), normals=mesh.vertex_normals.astype(np.float32),
                              texcoord_0=uv.astype(np.float32), indices=mesh.faces.astype(np.uint32),
                              material=pyrender_material(surface), mode=4)
    scene = pyrender.Scene(bg_color=(0.22, 0.23, 0.25, 1.0), ambient_light=(0.15, 0.15, 0.15))
    scene.add(pyrender.Mesh([prim]))
    eye = np.array([0.0, 0.4, 3.2])
    scene.add(pyrender.PerspectiveCamera(yfov=np.radians(40), aspectRatio=1.0), pose=look_at(eye, np.zeros(3)))
    scene.add(pyrender.DirectionalLight(intensity=3.5), pose=look_at(np.array([-2.0, 2.5, 2.0]), np.zeros(3)))
    color, _ = offscreen_renderer(CELL).render(scene)
    return color.astype(np.float32) / 255


def material_preview(maps: MaterialMaps) -> np.ndarray:
    """(CELL, 2 * CELL, 3) sRGB: the flat tile under the SVBRDF renderer and the sphere, side by side."""
    m = maps.downsampled(RENDER_SIZE)
    tiles = [Image.fromarray((np.clip(t, 0, 1) * 255 + 0.5).astype(np.uint8)).resize((CELL, CELL), Image.LANCZOS)
             for t in (_flat_tile(m), _sphere(m, None))]
    return np.concatenate([np.asarray(t, np.float32) / 255 for t in tiles], axis=1)


def contact_sheet(path: str | Path, out: str | Path, per_page: int | None = None) -> Path | list[Path]:
    """One sheet, or with `per_page` and more materials than that, pages `out` stem_001, _002, ...
    (returned as a list), each labelled with its page. Maps are downsampled as they are read, so
    hundreds of 4K materials fit in memory."""
    rows = rows_from(path)
    if not rows:
        raise SceneError(f"{path}: no generated materials (Materials with customData['matfuse']) or maps found")
    for row in rows:
        row.maps = row.maps.downsampled(RENDER_SIZE)  # a 4096^2 material renders as fast as a 256^2 one
    if not per_page or len(rows) <= per_page:
        return _sheet(rows, out, "")
    out = Path(out)
    pages = [rows[i:i + per_page] for i in range(0, len(rows), per_page)]
    return [_sheet(page, out.with_name(f"{out.stem}_{n:03d}{out.suffix}"), f"page {n} of {len(pages)}")
            for n, page in enumerate(pages, 1)]


def _sheet(rows: list[SheetRow], out: str | Path, title: str) -> Path:
    columns = [*MAP_NAMES, "flat render", "sphere"]
    sheet = Image.new("RGB", (CELL * len(columns), (CELL + LABEL) * len(rows) + 20), (30, 31, 34))
    draw = ImageDraw.Draw(sheet)
    for c, name in enumerate(columns):
        draw.text((c * CELL + 4, 4), name, fill=(220, 220, 220))
    if title:
        draw.text((CELL * len(columns) - 90, 4), title, fill=(220, 220, 220))
    for r, row in enumerate(rows):
        y = 20 + r * (CELL + LABEL)
        draw.text((4, y + 4), row.label[:110], fill=(240, 240, 240))
        m = row.maps
        tiles = [m.diffuse, m.normal, np.repeat(m.roughness, 3, axis=2), m.specular, _flat_tile(m), _sphere(m, row.material)]
        for c, tile in enumerate(tiles):
            img = Image.fromarray((np.clip(tile, 0, 1) * 255 + 0.5).astype(np.uint8)).resize((CELL, CELL), Image.LANCZOS)
            sheet.paste(img, (c * CELL, y + LABEL))
    return write_image(out, np.asarray(sheet, np.float32) / 255)
