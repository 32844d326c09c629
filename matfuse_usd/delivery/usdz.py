"""A usdz package of an output folder: its root layer and everything it references (the materials
layer, the textures, the registered thumbnail) in one file beside it."""

from __future__ import annotations

from pathlib import Path

from pxr import UsdUtils

from ..errors import OutputError, printable
from ..textures import replacing


def package_usdz(root_layer: Path) -> Path:
    """OUT/<stem>.usdz beside `root_layer`, written under a temporary name and renamed."""
    out = root_layer.with_suffix(".usdz")
    with replacing(out) as tmp:
        if not UsdUtils.CreateNewUsdzPackage(str(root_layer), str(tmp)):
            raise OutputError(f"{printable(root_layer)}: usdz packaging failed")
    return out
