"""The `matfuse:` attributes a request may carry, with the USD value types each accepts.

Every value is checked on its own (type, finiteness, range), so that one wrongly typed attribute
fails its request with one line naming it, and never the scene. Unknown `matfuse:` properties are
reported with the nearest known name (a misspelled attribute would otherwise be silently ignored).
"""

from __future__ import annotations

import difflib
import hashlib
import math
import os
import stat
import tempfile
from pathlib import Path

from pxr import Ar, Sdf, Usd

from ..errors import RequestError, printable
from ..limits import DEFAULT_MAX_IMAGE_PIXELS
from ..textures import TextureError, image_size, read_image
from .schema import NAMESPACE

INT = ("int", "uint", "int64", "uint64", "uchar")
REAL = ("float", "double", "half") + INT
COLOURS = ("color3f[]", "color3d[]", "color3h[]", "float3[]", "double3[]", "half3[]")
STRINGS = ("string", "token")
STRING_ARRAYS = ("string[]", "token[]")

# name (without the namespace): the USD value types accepted for it
ATTRIBUTES = {
    "prompt": STRINGS,
    "palette": COLOURS,
    "palette:hex": STRING_ARRAYS,
    "sketch": ("asset",),
    "image": ("asset",),
    "image:mode": STRINGS,
    "photo": ("asset",),
    "photo:fit": STRINGS,
    "seed": INT,
    "resolution": INT,
    "extent": REAL,
    "steps": INT,
    "guidanceScale": REAL,
    "sampler": STRINGS,
    "tileable": ("bool",),
    "priors": STRINGS,
    "model": STRINGS + ("asset",),
    "edit:maps": STRING_ARRAYS,
    "edit:mask": ("asset",),
}
RELATIONSHIPS = ("edit:source",)

MAX_IMAGE_BYTES = 1 << 30
_FLOAT_FORMATS = ("half", "float", "double")


def type_name(attr: Usd.Attribute) -> str:
    """The type of the value the attribute gives: that of the strongest spec holding a default, which
    may differ from a schema's declared type (USD then returns the authored value as it is)."""
    for spec in attr.GetPropertyStack():
        if spec.HasDefaultValue():
            return str(spec.typeName)
    return str(attr.GetTypeName())


def check_type(name: str, attr: Usd.Attribute) -> str | None:
    """None, or why the attribute's type does not fit its name."""
    accepted = ATTRIBUTES[name]
    if type_name(attr) in accepted:
        return None
    return f"expected {_kind(accepted)}, got {type_name(attr)}"


def _kind(accepted: tuple[str, ...]) -> str:
    if accepted == INT:
        return "an int"
    if accepted == REAL:
        return "a number (float or int)"
    if accepted == COLOURS:
        return "a color3f[] array"
    if accepted == STRING_ARRAYS:
        return "a string[] or token[] array"
    return " or ".join(accepted)


def check_number(value, lo: float, hi: float) -> str | None:
    if isinstance(value, float) and not math.isfinite(value):
        return f"{value} is not a finite number"
    if not lo <= value <= hi:
        return f"{value} is outside {lo}..{hi}"
    return None


def unknown_properties(prim: Usd.Prim) -> list[tuple[str, str]]:
    """(property name, hint) for each authored `matfuse:` property that no request reads."""
    known = set(ATTRIBUTES) | set(RELATIONSHIPS)
    found = []
    for prop in prim.GetAuthoredPropertiesInNamespace(NAMESPACE):
        name = prop.GetName().removeprefix(f"{NAMESPACE}:")
        if name in known:
            continue
        close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
        hint = f" (did you mean {NAMESPACE}:{close[0]}?)" if close else ""
        found.append((prop.GetName(), f"unknown attribute, ignored{hint}"))
    return found


def local_file(resolved: str) -> str:
    """A file path for an asset's resolved path: itself, or for a file inside a package (a .usdz's
    `scene.usdz[requests/sketch.png]`) a copy of its bytes in the temporary folder, named by their
    digest, so image readers can open it. Raises RequestError when it cannot be read."""
    if not Ar.IsPackageRelativePath(resolved):
        return resolved
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    inner = Ar.SplitPackageRelativePathInner(resolved)[1]
    if not asset:
        raise RequestError(f"cannot read {printable(inner)} inside {printable(Ar.SplitPackageRelativePathOuter(resolved)[0])}")
    if asset.GetSize() > MAX_IMAGE_BYTES:
        raise RequestError(f"{printable(inner)} is {asset.GetSize() / 2**20:.0f} MB, above the "
                           f"{MAX_IMAGE_BYTES >> 20} MB cap")
    data = bytes(asset.GetBuffer())
    folder = Path(tempfile.gettempdir()) / "matfuse-usd-packaged" / hashlib.sha256(data).hexdigest()[:16]
    path = folder / Path(inner).name
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{path.name}.{os.getpid()}.tmp"
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return str(path)


def check_image_file(path: str, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS, label: str | None = None) -> None:
    """Raises RequestError (no prim or attribute yet) unless `path` is a regular, readable image file
    within the pixel cap whose float pixels, if any, are all finite. Never opens a FIFO or device
    (an open of one would hang or read forever). Messages name the file as `label` (as authored)."""
    shown = printable(label or path)
    try:
        info = os.stat(path)
    except OSError as err:
        raise RequestError(f"cannot read {shown}: {err.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise RequestError(f"{shown} is not a regular file")
    if info.st_size > MAX_IMAGE_BYTES:
        raise RequestError(f"{shown} is {info.st_size / 2**20:.0f} MB, above the "
                           f"{MAX_IMAGE_BYTES >> 20} MB cap")
    try:
        width, height, fmt = image_size(path, with_format=True)
    except TextureError as err:
        raise RequestError(f"unreadable image {shown}: {err.args[0].split(': ', 1)[-1]}") from None
    if width * height > max_pixels:
        raise RequestError(f"{shown} is {width}x{height}, above the cap of {max_pixels} pixels "
                           f"(--max-image-pixels)")
    if fmt in _FLOAT_FORMATS:  # a NaN or inf texel would poison every step of the sampler
        import numpy as np
        if not np.isfinite(read_image(path)).all():
            raise RequestError(f"{shown} holds NaN or infinite pixels")


def asset_path(attr: Usd.Attribute) -> Sdf.AssetPath | None:
    value = attr.Get()
    return value if isinstance(value, Sdf.AssetPath) else None
