"""`matfuse-usd export`: each generated material as a self-contained folder, what an asset library
ingests:

    FOLDER/<Material>/
        diffuse.png specular.png roughness.png     MatFuse's specular-workflow maps
        basecolor.png metallic.png                 the metal/rough set (per-texel conversion)
        normal.png normal_directx.png              both normal conventions
        <Material>.mtlx                            MaterialX OpenPBR, reading the files beside it
        <Material>.glb                             glTF on a unit quad, textures embedded
        preview.png                                flat render and sphere
        material.json                              provenance, conventions and the file list

Each folder is written under a temporary name and renamed into place, so a library never sees a
half-exported material; an existing folder of the same name is replaced only when it is a previous
export (its material.json says so), and anything else in the way is refused before any work.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from ..errors import OutputError, SceneError, printable
from ..maps import MaterialMaps
from ..textures import find_map_files, read_maps, temp_path, write_image
from ..usd.read_back import generated_materials, is_tileable
from ..usd.scene import open_scene
from .gltf import write_material_glb
from .mtlx import document, network, write_document
from .texture_maps import to_directx


def export_library(source: str | os.PathLike, folder: str | os.PathLike) -> list[Path]:
    """Export every generated material of an output scene, or the one material of a maps folder."""
    source = Path(source)
    items = []  # (name, maps, tileable, provenance)
    if source.is_dir():
        items.append((source.name, read_maps(find_map_files(source)), True, {"source": str(source.resolve())}))
    else:
        stage = open_scene(source)  # kept alive while its prims are read
        for found in generated_materials(stage):
            items.append((found.material.GetPrim().GetName(), found.maps, is_tileable(found.material),
                          {**found.provenance, "material": str(found.material.GetPath())}))
    if not items:
        raise SceneError(f"{source}: no generated materials (Materials with customData['matfuse']) to export")
    folder = Path(folder)
    used: set[str] = set()
    named = [(_unique(re.sub(r"[^A-Za-z0-9_]", "_", name) or "Material", used), *rest) for name, *rest in items]
    for name, *_ in named:  # all refused before anything is written
        check_export_target(folder / name)
    return [export_material(name, maps, tileable, provenance, folder / name)
            for name, maps, tileable, provenance in named]


def is_previous_export(path: Path) -> bool:
    """Whether `path` is a folder this command wrote: a real folder (not a link) whose material.json
    names it and lists its files."""
    if path.is_symlink() or not path.is_dir() or not (path / "material.json").is_file():
        return False
    try:
        info = json.loads((path / "material.json").read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(info, dict) and info.get("name") == path.name and isinstance(info.get("files"), dict)


def check_export_target(path: Path) -> None:
    """Refuse (before any work) to replace what is not a previous export (a link included: what it
    points to is not ours to replace)."""
    if (path.exists() or path.is_symlink()) and not is_previous_export(path):
        raise OutputError(f"{printable(path)}: exists and is not a material exported by matfuse-usd; it would "
                          "be replaced: export into another folder", refused=True)


def export_material(name: str, maps: MaterialMaps, tileable: bool, provenance: dict, path: Path) -> Path:
    from ..preview.sheet import material_preview  # torch and the renderer only when exporting
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    tmp.mkdir()
    try:
        base, metallic, _ = maps.to_metallic_roughness()
        images = {**dict(maps.items()), "normal_directx": to_directx(maps.normal), "basecolor": base,
                  "metallic": metallic}
        files = {key: write_image(tmp / f"{key}.png", pixels).name for key, pixels in images.items()}
        graph = network({key: files[key] for key in ("basecolor", "metallic", "roughness", "normal")}, tileable)
        files["mtlx"] = write_document(document({name: graph}), tmp / f"{name}.mtlx").name
        files["glb"] = write_material_glb(name, maps, tileable, tmp / f"{name}.glb").name
        files["preview"] = write_image(tmp / "preview.png", material_preview(maps)).name
        info = {"exporter": "matfuse-usd", "name": name, "resolution": list(maps.resolution), "tileable": tileable,
                "workflow": "specular", "normalConvention": "opengl (normal.png), directx (normal_directx.png)",
                "files": files, "provenance": _plain(provenance)}
        (tmp / "material.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        old = temp_path(path.with_name(path.name + "-old"))
        if path.exists():
            check_export_target(path)  # still a previous export: checked again just before it is replaced
            os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def _unique(name: str, used: set[str]) -> str:
    candidate, index = name, 1
    while candidate.lower() in used:
        candidate, index = f"{name}_{index}", index + 1
    used.add(candidate.lower())
    return candidate


def _plain(value):
    """USD customData (VtDictionary, VtArrays) as JSON values."""
    if hasattr(value, "items"):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) or type(value).__name__.endswith("Array"):
        return [_plain(v) for v in value]
    return value if isinstance(value, (str, int, float, bool, type(None))) else str(value)
