"""Texture files through OpenImageIO: read any format it reads, write PNG / EXR atomically.

Values are taken as stored (an 8-bit sRGB PNG gives its encoded values / 255); colour
decoding belongs to whoever interprets the map, as USD's `sourceColorSpace` says.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import signal
import socket
import stat
import struct
import time
import zlib
from pathlib import Path

import numpy as np

from .imaging_libraries import oiio
from .errors import MatfuseError
from .maps import MAP_NAMES, MaterialMaps, linear_to_srgb

READ_EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".tga", ".bmp", ".hdr")
WRITE_FORMATS = {"png8": ("png", "uint8"), "png16": ("png", "uint16"), "exr": ("exr", "half"),
                 "exr32": ("exr", "float")}  # exr32: lossless, for the batch cache


_HOST = socket.gethostname().replace(".", "_").replace("-", "_") or "host"
_TEMP = re.compile(r"^\.(?P<stem>.*)\.(?P<host>[^.]+)-(?P<pid>\d+)\.tmp(?P<suffix>\.[^.]*)?$")


def temp_path(path: str | os.PathLike, pid: int | None = None) -> Path:
    """A hidden sibling to write first and rename: the real extension stays last (OIIO and USD pick
    their writer by it) and the name says which host and process (`pid`, default this one) writes it."""
    path = Path(path)
    return path.with_name(f".{path.stem}.{_HOST}-{os.getpid() if pid is None else pid}.tmp{path.suffix}")


@contextlib.contextmanager
def replacing(path: str | os.PathLike):
    """The one atomic write of a file: yields a temporary name beside `path` to write to; when the
    block ends it is flushed to the disk and renamed over `path` (a reader sees the old file or the
    new one, never part of one); when the block raises it is removed and `path` is left as it was.

        with replacing(report) as tmp:
            tmp.write_text(text)
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        sync_file(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def is_stale_temp(path: str | os.PathLike, max_age: float = 86400.0) -> bool:
    """A temporary of a writer that is gone: a dead process on this host, or a day old elsewhere."""
    found = _TEMP.match(Path(path).name)
    if not found:
        return False
    if found["host"] != _HOST:
        return time.time() - Path(path).stat().st_mtime > max_age
    try:
        os.kill(int(found["pid"]), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


class TextureError(MatfuseError):
    """A texture that cannot be read or written; the message names the file."""


MAX_CHANNELS = 4  # channels read of an image: RGBA


def read_image(path: str | os.PathLike, unassociated: bool = False) -> np.ndarray:
    """(H, W, C) float32; 8/16-bit files scaled to [0, 1], float files as stored. `unassociated`: the
    colour as stored beside its alpha (a PNG's), not multiplied by it as OpenImageIO does by default."""
    path = str(path)
    _require_regular(path)
    _require_whole_png(path, check_crc=True)
    config = oiio.ImageSpec()
    if unassociated:
        config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise TextureError(f"{path}: cannot read image: {_first_line(oiio.geterror()) or 'unknown format'}")
    try:
        # at most RGBA: nothing here uses more, and an EXR of a thousand channels would not fit in memory
        pixels = inp.read_image(0, 0, 0, min(inp.spec().nchannels, MAX_CHANNELS), "float")
        problem = inp.geterror()  # libjpeg fills a cut-short file in grey, and only warns
        if pixels is None or "Premature end" in problem:
            raise TextureError(f"{path}: cannot decode the image, it is cut short or corrupt ({_first_line(problem)})")
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32)
    return pixels[..., None] if pixels.ndim == 2 else pixels


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _require_whole_png(path: str, check_crc: bool = False) -> None:
    """A PNG's chunks, walked from the header to IEND (and with `check_crc`, each one's CRC): a file
    cut short or damaged is refused here in one line, before libpng prints its own lines on the
    host's stderr. Files that are not PNGs are left to their readers."""
    with open(path, "rb") as f:
        if f.read(8) != PNG_SIGNATURE:
            return
        size, first = os.fstat(f.fileno()).st_size, True
        while True:
            head = f.read(8)
            if len(head) < 8:
                raise TextureError(f"{path}: cannot decode the image, it is cut short (no IEND chunk)")
            length, kind = struct.unpack(">I4s", head)
            if first and kind != b"IHDR":
                raise TextureError(f"{path}: cannot decode the image, it is corrupt (no IHDR chunk first)")
            if length > 2**31 - 1 or f.tell() + length + 4 > size:
                raise TextureError(f"{path}: cannot decode the image, it is cut short (its "
                                   f"{kind.decode('latin-1')} chunk runs past the end)")
            if check_crc:
                data, crc = f.read(length), struct.unpack(">I", f.read(4))[0]
                if zlib.crc32(data, zlib.crc32(kind)) != crc:
                    raise TextureError(f"{path}: cannot decode the image, it is corrupt (the CRC of its "
                                       f"{kind.decode('latin-1')!r} chunk does not match)")
            else:
                f.seek(length + 4, os.SEEK_CUR)
            if kind == b"IEND":
                return
            first = False


def _require_regular(path: str | os.PathLike) -> None:
    """A device or FIFO (a link to /dev/zero) would be read for ever: only regular files are images."""
    if not os.path.isfile(path):
        kind = "no such file" if not os.path.lexists(path) else "not a regular file (a folder, device or FIFO)"
        raise TextureError(f"{path}: {kind}")


def _first_line(message: str) -> str:
    """The first line of a decoder's report (libpng's come as several, repeating themselves)."""
    return next((line.strip() for line in message.splitlines() if line.strip()), "")


def read_colour_image(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) sRGB-encoded float32 in [0, 1], as a photo or reference is meant: grey expanded to
    RGB, alpha dropped (the colour as stored, never darkened by it), 8/16-bit values as stored, float
    files (EXR, HDR: scene-linear) encoded."""
    pixels = read_image(path, unassociated=True)
    channels = pixels.shape[2]
    rgb = np.repeat(pixels[..., :1], 3, axis=2) if channels < 3 else pixels[..., :3]
    if image_size(path, with_format=True)[2] in ("half", "float", "double"):
        rgb = linear_to_srgb(rgb)
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def image_size(path: str | os.PathLike, with_format: bool = False):
    """(width, height) from the header alone; with `with_format`, (width, height, pixel type name)."""
    _require_regular(path)
    _require_whole_png(str(path))
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise TextureError(f"{path}: cannot read image: {_first_line(oiio.geterror()) or 'unknown format'}")
    spec = inp.spec()
    inp.close()
    return (spec.width, spec.height, str(spec.format)) if with_format else (spec.width, spec.height)


def write_image(path: str | os.PathLike, pixels: np.ndarray, fmt: str = "png8", content_named: bool = False) -> Path:
    """Write (H, W, C) float pixels; the file appears complete or not at all: written under a
    temporary name, flushed to disk, decoded back in full and only then renamed. With
    `content_named`, the file's name gets the first 8 hex digits of its bytes' sha256
    (`diffuse.png` -> `diffuse.1a2b3c4d.png`): a new file never replaces one that a committed layer
    still uses, and the same pixels give the same name again. Returns the final path."""
    ext, dtype = WRITE_FORMATS[fmt]
    path = Path(path)
    if path.suffix.lower() != f".{ext}":
        raise TextureError(f"{path}: a {fmt} texture needs the .{ext} extension")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if ext == "png":
        pixels = np.clip(pixels, 0.0, 1.0)
    pixels = np.ascontiguousarray(pixels)
    height, width, channels = pixels.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    fault_point(path)
    tmp = temp_path(path)
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise TextureError(f"{path}: no writer: {oiio.geterror()}")
    spec = oiio.ImageSpec(width, height, channels, dtype)
    if ext == "exr":
        spec.attribute("compression", "zip")
        spec.attribute("DateTime", "")  # else OpenEXR stamps the time: the same pixels would differ in bytes
    try:
        if not out.open(str(tmp), spec) or not out.write_image(pixels):
            raise TextureError(f"{path}: cannot write image: {_space_hint(out.geterror())}")
        out.close()
        sync_file(tmp)
        _check_decodes(tmp, path, (height, width, channels))
        final = path.with_name(f"{path.stem}.{file_digest(tmp)[:8]}{path.suffix}") if content_named else path
        os.replace(tmp, final)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)
        raise
    return final


def _check_decodes(tmp: Path, path: Path, shape: tuple[int, int, int]) -> None:
    """A full decode: a file cut short by a full disk (libpng: "hit end of file") fails here."""
    try:
        pixels = read_image(tmp)
    except TextureError as err:
        raise TextureError(f"{path}: written file does not decode: {_space_hint(str(err))}") from None
    if pixels.shape != shape:
        raise TextureError(f"{path}: written file decodes to {pixels.shape}, not {shape}")


def _space_hint(message: str) -> str:
    """OpenImageIO reports a full disk as a failed write or a short file; say which it was."""
    return message or "write failed (disk full?)"


def open_regular(path: str | os.PathLike):
    """A regular file opened for binary reading; OSError for a FIFO, device or folder, which a
    plain open would block on (a FIFO) or read for ever (/dev/zero)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file (a pipe, device or folder)", str(path))
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_json(path: str | os.PathLike, limit: int = 1 << 20):
    """The JSON value in a regular file of at most `limit` bytes; None for anything else (missing,
    a FIFO or device, larger, not JSON): a record the tool reads back, never trusted to be one."""
    try:
        with open_regular(path) as f:
            text = f.read(limit + 1)
        return json.loads(text) if len(text) <= limit else None
    except (OSError, ValueError):
        return None


def file_digest(path: str | os.PathLike) -> str:
    """sha256 of a regular file's bytes (hex)."""
    digest = hashlib.sha256()
    with open_regular(path) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def sync_file(path: str | os.PathLike) -> None:
    """Flush a written file to the disk (a rename after a crash must not expose an empty file)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sync_dir(folder: str | os.PathLike) -> None:
    """Make the renames inside a folder durable."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems cannot sync a folder; the renames are still atomic
    finally:
        os.close(fd)


# Fault injection for the tests of the output's guarantees. MATFUSE_FAULT_AT="N:kill" SIGKILLs
# the process, "N:term" SIGTERMs it, "N:enospc" raises a full-disk error, at the Nth file an output
# run writes; the file is named on stderr first, so a test knows which write its fault hit.
_FAULTS = {"count": 0}


def fault_point(path: str | os.PathLike) -> None:
    spec = os.environ.get("MATFUSE_FAULT_AT")
    if not spec:
        return
    _FAULTS["count"] += 1
    at, _, kind = spec.partition(":")
    if _FAULTS["count"] != int(at):
        return
    os.write(2, f"MATFUSE_FAULT_AT {spec}: {path}\n".encode())
    if kind in ("kill", "term"):
        os.kill(os.getpid(), signal.SIGKILL if kind == "kill" else signal.SIGTERM)
        return  # a SIGTERM is raised by its handler, if any, before the next line runs
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def find_map_files(folder: str | os.PathLike, all_maps: bool = True) -> dict[str, Path]:
    """The `diffuse.*`, `normal.*`, `roughness.*`, `specular.*` files of a material folder; with
    `all_maps` False, those it has (at least one)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise TextureError(f"{folder}: not a folder of material maps")
    found = {}
    for name in MAP_NAMES:
        matches = sorted(p for p in folder.iterdir()
                         if p.stem.lower() == name and p.suffix.lower() in READ_EXTENSIONS)
        if len(matches) > 1:  # which one was meant is the user's to say
            raise TextureError(f"{folder}: {len(matches)} {name} maps ({', '.join(p.name for p in matches)}); "
                               "keep one")
        if matches:
            _require_regular(matches[0])  # before anything reads it (a link to /dev/zero reads for ever)
            found[name] = matches[0]
        elif all_maps or (name == MAP_NAMES[-1] and not found):
            missing = name if all_maps else MAP_NAMES[0]
            raise TextureError(f"{folder}: no {missing} map (expected {missing}.png, .jpg, .exr or .tif)")
    return found


def read_maps(folder_or_files) -> MaterialMaps:
    """Maps from a material folder, or from a {map name: path} dict."""
    files = folder_or_files if isinstance(folder_or_files, dict) else find_map_files(folder_or_files)
    arrays = {name: read_image(files[name]) for name in MAP_NAMES}
    for name, arr in arrays.items():
        if arr.shape[2] == 4:  # drop alpha
            arrays[name] = arr[..., :3]
    try:
        return MaterialMaps(**arrays)
    except ValueError as err:
        raise TextureError(f"{Path(files['diffuse']).parent}: {err}") from None


def map_file_name(stem: str, map_name: str, fmt: str = "png8") -> str:
    """Deterministic texture file name for one map of one material."""
    return f"{stem}_{map_name}.{WRITE_FORMATS[fmt][0]}"


def write_maps(maps: MaterialMaps, folder: str | os.PathLike, stem: str, fmt: str = "png8",
               content_named: bool = False) -> dict[str, Path]:
    """Write the four maps; returns {map name: path}. Roughness stays one channel."""
    return {name: write_image(Path(folder) / map_file_name(stem, name, fmt), arr, fmt, content_named)
            for name, arr in maps.items()}


def estimated_bytes(resolution: int, fmt: str = "png8") -> int:
    """An upper bound on the four maps' files: uncompressed 3 + 3 + 1 + 3 channels."""
    per_channel = {"png8": 1, "png16": 2, "exr": 2}[fmt]
    return resolution * resolution * 10 * per_channel + 4096
