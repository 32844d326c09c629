"""The rules of an output folder: what may be written there, how much room a run needs, what a
finished run may clean up.

A run writes every texture and the materials layer under names no committed layer uses (their
content's hash), verifies each, and only then replaces the root layer: the one rename that switches
the output from the previous run to this one. Until then, a kill, a full disk or a bad write leaves
the previous output exactly as it was; afterwards, files that no root layer in the folder refers to
any longer are removed (the previous run's, or a killed run's).
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import uuid
from pathlib import Path

from pxr import Sdf, Tf, UsdUtils

from ..checks import has_control_character, is_system_folder
from ..errors import OutputError, printable
from ..textures import TextureError, is_stale_temp
from .scene import quiet_usd

LOCK_NAME = ".matfuse.lock"
TEXTURE_DIR = "textures"
# Files a run writes; only these are ever removed, and only when no root layer refers to them.
_OWNED_TEXTURE = re.compile(r"^.+_(diffuse|basecolor|normal|roughness|specular|metallic)\.[0-9a-f]{8}\.(png|exr)$")  # in textures/
_OWNED_LAYER = re.compile(r"^.+\.materials\.[0-9a-f]{8}\.usda$")  # and marked as ours inside
_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def is_output_layer(path: str | os.PathLike, role: str = "root") -> bool:
    """Whether a layer was written by this package: a root layer (which may take our thumbnail), a
    materials layer (`role="materials"`), or either (`role="any"`)."""
    if not Path(path).is_file():  # a FIFO or device would block the open
        return False
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    except Tf.ErrorException:
        return False
    if not layer or "matfuse" not in layer.customLayerData:
        return False
    return role == "any" or dict(layer.customLayerData["matfuse"]).get("role", "root") == role


def thumbnail_name(stem: str) -> str:
    """The picture of the output `<stem>.usda`: named after it, so outputs of two scenes can share
    a folder without sharing a thumbnail."""
    return f"{stem}_thumbnail.png"


def source_files(source_root: str | os.PathLike) -> set[Path]:
    """Every file the source scene uses or may use: its layers (sublayers, references, payloads,
    variants not selected too) and the assets its layers name."""
    with quiet_usd():  # unresolvable assets are the scene's own business here, not raw USD lines
        layers, assets, _ = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(source_root)))
    files = {Path(layer.realPath).resolve() for layer in layers if layer.realPath}
    files |= {Path(a).resolve() for a in assets if a}
    files.add(Path(source_root).resolve())
    return files


def check_output_dir(out_dir: str | os.PathLike, source_root: str | os.PathLike | None = None) -> Path:
    """The resolved output folder, created; raises OutputError (before any work) when it is a
    system folder, not a folder, not writable, or holds the source scene's own root layer name."""
    out = Path(out_dir).expanduser().resolve()
    text = out.as_posix()
    if is_system_folder(out):
        raise OutputError(f"{printable(out)}: refusing to write into a system folder; give a folder of its own",
                          refused=True)
    if "\\" in text and os.sep == "/":
        raise OutputError(f"{printable(out)}: a backslash in the output folder's path: USD reads it as a folder "
                          "separator when it resolves the output's relative paths; give a folder without one",
                          refused=True)
    for path, what in ((out, "the output folder's path"), (source_root, "the source scene's path")):
        if path is not None and has_control_character(str(path)):
            raise OutputError(f"{printable(path)}: a control character (a newline, a tab) in {what}: USD cannot "
                              "write an asset path holding one; rename it or give another --out", refused=True)
    writable_folder(out)
    for name in (TEXTURE_DIR, "materials"):  # the folders a run writes into must be the output's own
        inner = out / name
        if inner.is_symlink() and not inner.resolve().is_relative_to(out):
            raise OutputError(f"{printable(inner)}: is a link to {printable(inner.resolve())}, outside the output "
                              "folder; the run would write and clean up there: remove the link or give another "
                              "--out", refused=True)
    if source_root is not None:  # the run's other files are content-named and never replace a file
        source = Path(source_root).resolve()
        used = source_files(source)
        for name in (f"{source.stem}.usda", thumbnail_name(source.stem)):
            if out / name in used:
                raise OutputError(f"{printable(out / name)}: the output would overwrite a file the source scene "
                                  "uses; give another --out", refused=True)
        for name in (f"{source.stem}.usda", thumbnail_name(source.stem), f"{source.stem}.mtlx", f"{source.stem}.glb"):
            if (out / name).is_symlink():
                raise OutputError(f"{printable(out / name)}: is a symbolic link; the output would replace it: "
                                  "remove it or give another --out", refused=True)
        root = out / f"{source.stem}.usda"
        if root.exists() and not is_output_layer(root):  # e.g. scene.usda beside the scene.usdc converted
            raise OutputError(f"{printable(root)}: exists and is not an output of matfuse-usd; the output "
                              "would replace it: give another --out", refused=True)
    return out


def writable_folder(folder: str | os.PathLike) -> Path:
    """`folder`, created; raises OutputError (refused, before any work) when it cannot take files:
    not a folder, on a read-only filesystem, a name too long, no permission."""
    folder = Path(folder)
    try:
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"{printable(folder)}: exists and is not a folder", refused=True)
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".matfuse-probe-{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise OutputError(f"{printable(folder)}: cannot write there ({err.strerror})", refused=True) from None
    return folder


def check_file_name(path: str | os.PathLike) -> None:
    """Refuse a file name longer than its filesystem takes (with room for the temporary name beside it)."""
    path = Path(path)
    try:
        limit = os.pathconf(path.parent if path.parent.exists() else "/", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if len(os.fsencode(path.name)) + 40 > limit:
        raise OutputError(f"{printable(path)}: the file name is too long ({len(os.fsencode(path.name))} bytes; "
                          f"this filesystem takes {limit - 40} here)", refused=True)


def check_picture_target(out: str | os.PathLike, source: str | os.PathLike, register: bool = False) -> None:
    """Refuse (before any work) a picture path that is a folder or a file the source uses (its layers,
    textures and other assets; a maps folder's files), other than the picture the source registers
    itself. With `register` (the source is an output that will point at the picture) the picture
    must lie inside the source's folder, so the delivered folder stays self-contained."""
    out, source = Path(out), Path(source)
    check_file_name(out)
    if out.is_dir():
        raise OutputError(f"{printable(out)}: is a folder; give an image file name", refused=True)
    target = out.resolve()
    writable_folder(target.parent)
    if source.is_dir():
        used = {p.resolve() for p in source.iterdir()}
    else:
        used = source_files(source) - {registered_thumbnail(source)}
    if target in used:
        raise OutputError(f"{printable(out)}: is a file {printable(source)} uses; the picture would overwrite it: "
                          "give another file", refused=True)
    folder = source.resolve().parent
    if register and not target.is_relative_to(folder):
        raise OutputError(f"{printable(out)}: lies outside the output folder {printable(folder)}, and the output "
                          f"registers its thumbnail by a path that must move with it: write it inside, e.g. "
                          f"{printable(folder / thumbnail_name(source.stem))}", refused=True)


def registered_thumbnail(layer_path: str | os.PathLike) -> Path | None:
    """The resolved default thumbnail an output root layer registers on its default prim, if any."""
    if not Path(layer_path).is_file():
        return None
    layer = Sdf.Layer.OpenAsAnonymous(str(layer_path))
    if not layer or not layer.defaultPrim:
        return None
    prim = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim))
    previews = dict(prim.assetInfo).get("previews", {}) if prim else {}
    image = dict(dict(dict(previews).get("thumbnails", {})).get("default", {})).get("defaultImage")  # AssetPreviewsAPI
    if not isinstance(image, Sdf.AssetPath) or not image.path:
        return None
    return (Path(layer_path).resolve().parent / image.path).resolve()


def check_space(out_dir: str | os.PathLike, needed: int) -> None:
    """Refuse up front when the folder's filesystem clearly lacks the room (less than half of the
    upper bound `needed`: PNGs compress, so the bound is generous)."""
    free = shutil.disk_usage(out_dir).free
    if free < needed // 2:
        raise OutputError(f"{printable(out_dir)}: no space left (needed ~{_mb(needed)} MB, "
                          f"{_mb(free)} MB free)", refused=True)


def space_error(err: BaseException, out_dir: str | os.PathLike, needed: int) -> OutputError | None:
    """The one-line error for a write that failed for lack of space, else None."""
    if isinstance(err, OSError) and err.errno in _SPACE_ERRNOS:
        return OutputError(f"{printable(out_dir)}: no space left (needed ~{_mb(needed)} MB); the previous "
                           "output is unchanged")
    if isinstance(err, TextureError) and shutil.disk_usage(out_dir).free < max(needed // 8, 1 << 16):
        return OutputError(f"{printable(out_dir)}: no space left (needed ~{_mb(needed)} MB; {err}); the "
                           "previous output is unchanged")
    return None


def _mb(n: int) -> str:
    return f"{n / 2**20:.1f}"


def collect_garbage(out_dir: Path, keep: set[Path]) -> list[Path]:
    """Remove run files (content-named textures and materials layers) that no root layer of the
    folder refers to, and temporaries of writers that are gone. `keep`: never removed (the source)."""
    referenced = set(keep)
    for root in out_dir.glob("*.usda"):
        if root.is_file():  # never a FIFO or device named *.usda: opening one would block
            referenced |= _referenced_files(root)
    textures = out_dir / TEXTURE_DIR
    candidates = [(p, _is_our_layer) for p in out_dir.iterdir()]
    if textures.is_dir():
        candidates += [(p, lambda p: bool(_OWNED_TEXTURE.match(p.name))) for p in textures.iterdir()]
    removed = []
    for path, owned in candidates:
        if path.is_dir() and not path.is_symlink() and is_stale_temp(path):  # a dead writer's staging folder
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
            continue
        if not path.is_file() or path.resolve() in referenced:
            continue
        if is_stale_temp(path) or owned(path):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _is_our_layer(path: Path) -> bool:
    if not _OWNED_LAYER.match(path.name):
        return False
    try:
        layer = Sdf.Layer.OpenAsAnonymous(str(path), metadataOnly=True)
    except Exception:  # noqa: BLE001  (unreadable: not known to be ours, so kept)
        return False
    return bool(layer) and dict(layer.customLayerData.get("matfuse", {})).get("role") == "materials"


def _referenced_files(root: Path) -> set[Path]:
    """The files an output root layer's run wrote, from the manifests in its customLayerData."""
    layer = Sdf.Layer.OpenAsAnonymous(str(root), metadataOnly=True)
    info = dict(layer.customLayerData.get("matfuse", {})) if layer else {}
    if not info.get("materialsLayer"):
        return set()
    materials = (root.parent / info["materialsLayer"]).resolve()
    files = {materials}
    mlayer = Sdf.Layer.OpenAsAnonymous(str(materials), metadataOnly=True) if materials.is_file() else None
    textures = dict(mlayer.customLayerData.get("matfuse", {})).get("textures", []) if mlayer else []
    files |= {(materials.parent / t).resolve() for t in textures}
    return files
