"""A thumbnail's place in an output's root layer: `UsdMedia.AssetPreviewsAPI` registration, or the
record that the scene has nothing to picture. Plain USD, no renderer."""

from __future__ import annotations

import os
from pathlib import Path

from pxr import Sdf, Usd, UsdMedia

from ..errors import MatfuseError, OutputError, printable
from ..textures import replacing
from ..usd.output import thumbnail_name


class ThumbnailError(MatfuseError):
    """A scene that cannot be pictured (nothing to draw, no default prim); one line naming the file."""


def register_thumbnail(root_layer_path: str | Path, image: str | Path) -> None:
    """Author AssetPreviewsAPI's default thumbnail on the layer file's default prim, in this layer
    only, and save it atomically."""
    layer = Sdf.Layer.FindOrOpen(str(root_layer_path))
    if not layer.defaultPrim:
        raise ThumbnailError(f"{root_layer_path}: no default prim to register the thumbnail on")
    rel = os.path.relpath(Path(image).resolve(), Path(root_layer_path).resolve().parent)
    register_thumbnail_in(layer, Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim), f"./{rel}")
    _save_atomically(layer, root_layer_path)


def register_thumbnail_in(layer: Sdf.Layer, prim_path: str | Sdf.Path, asset: str) -> None:
    """The one registration: AssetPreviewsAPI's default thumbnail `asset` on `prim_path`, authored in
    `layer` alone (an `over` when the layer has no opinion on the prim yet); nothing is saved."""
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadNone)
    prim = stage.GetPrimAtPath(prim_path) or stage.OverridePrim(prim_path)
    previews = UsdMedia.AssetPreviewsAPI.Apply(prim)
    previews.SetDefaultThumbnails(UsdMedia.AssetPreviewsAPI.Thumbnails(Sdf.AssetPath(asset)))


def record_no_thumbnail(root_layer_path: str | Path, reason: str) -> None:
    """Note in the output's root layer why it has no picture (a scene without meshes), so that a
    batch rerun knows the output is complete without one."""
    layer = Sdf.Layer.FindOrOpen(str(root_layer_path))
    data = dict(layer.customLayerData)
    data["matfuse"] = {**dict(data.get("matfuse", {})), "thumbnail": f"none: {reason}"}
    layer.customLayerData = data
    _save_atomically(layer, root_layer_path)


def _save_atomically(layer: Sdf.Layer, path: str | Path) -> None:
    with replacing(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OutputError(f"{printable(path)}: cannot write the layer")
    layer.Reload()


def thumbnail_is_current(root_layer_path: str | Path) -> bool:
    """Whether the layer file, as on disk now, registers its picture and the picture is there, or
    records that the scene has none."""
    root = Path(root_layer_path)
    layer = Sdf.Layer.OpenAsAnonymous(str(root))
    if not layer:
        return False
    if str(dict(layer.customLayerData.get("matfuse", {})).get("thumbnail", "")).startswith("none: "):
        return True
    prim = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim)) if layer.defaultPrim else None
    return bool(prim) and "thumbnails" in dict(prim.assetInfo).get("previews", {}) \
        and root.with_name(thumbnail_name(root.stem)).is_file()
