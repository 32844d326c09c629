"""`import-maps`: bind a material made from an existing map folder (MatFuse / MatSynth layout)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from pxr import Usd, UsdGeom, UsdShade

from ..delivery import Delivery
from ..limits import DEFAULT_MAX_IMAGE_PIXELS
from ..maps import MAP_NAMES
from ..request import MaterialRequest, RequestError
from ..textures import find_map_files, open_regular, read_maps
from .attributes import check_image_file
from .output_folder import write_output
from .writer import GeneratedMaterial, OutputPaths


def import_maps(stage: Usd.Stage, maps_dir: str | Path, prim_path: str, out_dir: str | Path,
                tileable: bool = True, delivery: Delivery = Delivery(), complete=None,
                max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> OutputPaths:
    """`complete(files, missing)` -> (maps, provenance), when given, makes the maps a folder lacks
    (`generate.complete_maps`); without it every map must be there. Each map must be within
    `max_pixels` (--max-image-pixels)."""
    prim = stage.GetPrimAtPath(prim_path)
    source = stage.GetRootLayer().realPath
    if not prim:
        raise RequestError("no such prim in the composed scene", file=source, prim=prim_path)
    if prim.IsInstanceProxy():
        raise RequestError("the prim is inside an instance, where nothing can be authored",
                           file=source, prim=prim_path)
    if prim.IsA(UsdShade.Material):
        target = "material"
    elif prim.IsA(UsdGeom.Imageable) or prim.IsA(UsdGeom.Subset):
        target = "geometry"
    else:
        raise RequestError(f"cannot bind a material to a {prim.GetTypeName() or 'typeless prim'}",
                           file=source, prim=prim_path)
    files = find_map_files(maps_dir, all_maps=complete is None)
    for file in files.values():  # within the image caps before any is decoded
        try:
            check_image_file(str(file), max_pixels)
        except RequestError as err:
            raise err.at(file=source, prim=prim_path) from None
    missing = [name for name in MAP_NAMES if name not in files]
    digest = hashlib.sha256()  # of the files' bytes one after another
    for file in files.values():
        with open_regular(file) as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    provenance = {"model": "import-maps", "source": str(Path(maps_dir).resolve()), "requestHash": digest.hexdigest()}
    if missing:
        maps, generated = complete(files, missing)
        provenance.update(generated, generatedMaps=missing)
    else:
        maps = read_maps(files)
    request = MaterialRequest(prim_path=str(prim.GetPath()), target=target, tileable=tileable,
                              resolution=maps.resolution[0] // 8 * 8 or 8)
    return write_output(stage, out_dir, [GeneratedMaterial(request, maps, provenance)], delivery)
