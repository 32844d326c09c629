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

A new folder is written under a temporary name and renamed into place, so a library never sees a
half-exported material. An existing folder of the same name is exported into again only when it is
a previous export, known by content: its material.json is ours and lists each file it wrote with
its size and sha256, and those files are still as written. Then each of our files is replaced
(written beside it and renamed over it) and the files someone added (a hand-painted height map, a
`refs/` folder) stay, untouched; a listed file changed since (an artist's edit), or any other folder
in the way, is refused before any work.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import OutputError, SceneError, printable
from ..limits import DEFAULT_MAX_IMAGE_PIXELS
from ..maps import MaterialMaps
from ..textures import file_digest, find_map_files, read_json, read_maps, temp_path, write_image
from ..usd.attributes import check_image_file
from ..usd.read_back import generated_materials, is_tileable
from ..usd.scene import open_scene
from .gltf import write_material_glb
from .mtlx import document, network, write_document
from .texture_maps import to_directx


def export_library(source: str | os.PathLike, folder: str | os.PathLike,
                   max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> list[Path]:
    """Export every generated material of an output scene, or the one material of a maps folder
    (each map within `max_pixels`)."""
    source = Path(source)
    items = []  # (name, maps, tileable, provenance)
    if source.is_dir():
        files = find_map_files(source)
        for file in files.values():  # within the image caps before any is decoded
            check_image_file(str(file), max_pixels)
        items.append((source.name, read_maps(files), True, {"source": str(source.resolve())}))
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


RECORD_NAME = "material.json"
RECORD_LIMIT = 1 << 20  # bytes: a record is a few KB; a larger file is not one


@dataclass
class PreviousExport:
    """What a folder holds of a previous export: our files ({key: file name}) and everything else."""
    ours: dict[str, str]
    others: list[str] = field(default_factory=list)  # names someone else put there


def previous_export(path: Path) -> PreviousExport | None:
    """The previous export in `path`, or None where it is not one: a real folder (not a link) whose
    material.json is ours (exporter, name) and lists, for each of its files, a size and sha256 that
    the file still has."""
    if path.is_symlink() or not path.is_dir():
        return None
    info = read_json(path / RECORD_NAME, RECORD_LIMIT)
    if not (isinstance(info, dict) and info.get("exporter") == "matfuse-usd" and info.get("name") == path.name
            and isinstance(info.get("files"), dict)):
        return None
    ours = {}
    for key, entry in info["files"].items():
        if not (isinstance(entry, dict) and isinstance(entry.get("name"), str) and "/" not in entry["name"]
                and entry["name"] not in ("", ".", "..", RECORD_NAME)):
            return None
        file = path / entry["name"]
        try:
            if file.is_symlink() or file.stat().st_size != entry.get("size") or file_digest(file) != entry.get("sha256"):
                return None
        except OSError:
            return None
        ours[key] = entry["name"]
    named = set(ours.values()) | {RECORD_NAME}
    return PreviousExport(ours, sorted(p.name for p in path.iterdir() if p.name not in named))


def check_export_target(path: Path) -> None:
    """Refuse (before any work) to export into what is not a previous export of ours, as it was
    written (a link included: what it points to is not ours)."""
    if (path.exists() or path.is_symlink()) and previous_export(path) is None:
        raise OutputError(f"{printable(path)}: exists and is not a material exported by matfuse-usd, as it was "
                          "exported (a file in it is not ours, or was changed since): export into another folder",
                          refused=True)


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
        listed = {key: {"name": file, "size": (tmp / file).stat().st_size, "sha256": file_digest(tmp / file)}
                  for key, file in files.items()}
        info = {"exporter": "matfuse-usd", "name": name, "resolution": list(maps.resolution), "tileable": tileable,
                "workflow": "specular", "normalConvention": "opengl (normal.png), directx (normal_directx.png)",
                "files": listed, "provenance": _plain(provenance)}
        (tmp / RECORD_NAME).write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        if path.exists() or path.is_symlink():
            _export_into(tmp, path)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def _export_into(new: Path, path: Path) -> None:
    """Our files of `new` moved over a previous export's in `path`, the record last; the previous
    export's own files it no longer has removed; every other file there kept."""
    previous = previous_export(path)  # checked again just before anything is replaced
    if previous is None:
        raise OutputError(f"{printable(path)}: changed while exporting; nothing in it was replaced", refused=True)
    clash = [name for name in previous.others if (new / name).exists()]
    if clash:  # someone put a file where this export writes one of its own
        raise OutputError(f"{printable(path / clash[0])}: not a file matfuse-usd exported, where this export "
                          "writes one: move it or export into another folder", refused=True)
    written = {p.name for p in new.iterdir()}
    for name in sorted(written - {RECORD_NAME}) + [RECORD_NAME]:
        os.replace(new / name, path / name)
    for name in set(previous.ours.values()) - written:
        (path / name).unlink(missing_ok=True)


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
