"""The batch cache: generated maps kept under OUT_ROOT/.cache by a content hash of what decides them.

A cache entry is a folder `.cache/KK/KEY` holding the maps as float32 EXR (exactly the model's
output, whatever the delivery's format) and record.json (the model and how it ran), renamed into
place complete. The key hashes the request, the model's weights, the sampler settings and the
package version (`cache_key`), so any process that shares OUT_ROOT finds what another made.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from filelock import FileLock

from .errors import OutputError, RequestError, printable
from .job import iter_job, provenance
from .options import JobOptions
from .maps import MAP_NAMES
from .textures import file_digest, is_stale_temp, read_json, read_maps, temp_path, write_maps
from .usd.writer import GeneratedMaterial
from .version import __version__

CACHE_DIR = ".cache"
_PIPELINES: dict = {}  # per process: each model loaded once

_WEIGHT_HASHES: dict = {}

def weights_hash(model: str) -> str:
    from .model.pipeline import DEFAULT_MODEL  # torch only when a batch runs
    folder = DEFAULT_MODEL if model == "default" else Path(model)
    weights = folder / "model.safetensors"
    key = str(weights)
    if key not in _WEIGHT_HASHES:
        try:
            _WEIGHT_HASHES[key] = file_digest(weights)
        except OSError as err:
            raise RequestError(f"cannot read the model's weights {printable(weights)}: {err.strerror}",
                               attribute="matfuse:model") from None
    return _WEIGHT_HASHES[key]


def estimator_hash() -> str:
    from .model.estimator import SHIPPED, WEIGHTS_NAME  # torch only when a batch runs
    weights = SHIPPED / WEIGHTS_NAME
    if str(weights) not in _WEIGHT_HASHES:
        _WEIGHT_HASHES[str(weights)] = file_digest(weights) if weights.is_file() else "none"
    return _WEIGHT_HASHES[str(weights)]


def cache_key(request, model: str, feature_cache: int = 0, dtype: str = "fp32") -> str:
    """What decides a material's maps (not the backend or device: they differ by float rounding)."""
    parts = {"request": request.content_hash(), "weights": weights_hash(model), "steps": request.steps,
             "sampler": request.sampler, "guidance": request.guidance_scale, "version": __version__}
    if request.is_photo:  # a photo's maps are the shipped estimator's where it has one
        parts["estimator"] = estimator_hash()
    if feature_cache > 1:  # caching changes the maps; without it, keys stay those of earlier runs
        parts["featureCache"] = feature_cache
    if dtype != "fp32":  # so does a lower precision
        parts["dtype"] = dtype
    blob = json.dumps(parts, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def cached_materials(requests: list, keys: list[str], options: JobOptions, cache: Path, source: str, counts: dict,
                     force: bool = False):
    """Each request's material from the `cache` folder (a GeneratedMaterial), in request order, or a
    RequestError; the missing ones (all of them with `force`) are generated into it first, all in
    one job so that they batch on the UNet as `generate`'s do (one per key: requests that hash
    alike are made once), and counted in counts["generated"].

    Locks are held alone and briefly, never while the model runs or the caller writes: an entry
    is made and written beside its place without one, then renamed into place under its lock
    unless another process put it there meanwhile (the first one in is kept and both use it), and
    read under it. Two processes that need the same missing entry at the same moment may both make
    it; that costs one model run, where waiting on the maker's lock held every other process back."""
    entries = {key: cache / key[:2] / key for key in keys}

    def is_missing(key):
        return force or entries[key].is_symlink() or _readable_record(entries[key]) is None

    to_make = {}  # key -> the first request that needs it
    for request, key in zip(requests, keys):
        if key not in to_make and is_missing(key):
            to_make[key] = request
    key_of = {request.prim_path: key for key, request in to_make.items()}
    failed = set()
    for item in iter_job(list(to_make.values()), options, _PIPELINES, source=source):
        if isinstance(item, RequestError):
            failed.add(key_of.get(item.prim))
            yield item
            continue
        key = key_of[item.request.prim_path]
        staged = _stage_entry(entries[key], item)  # its maps are not kept
        try:
            with FileLock(str(entries[key]) + ".lock"):
                if is_missing(key):
                    _put_entry(staged, entries[key])
        finally:  # what is left of it when another process was first, or the run is stopped
            shutil.rmtree(staged, ignore_errors=True)
        counts["generated"] += 1
    for request, key in zip(requests, keys):
        if key not in failed:
            with FileLock(str(entries[key]) + ".lock"):  # a --force run elsewhere may be replacing it
                record = _readable_record(entries[key]) or {"model": "unknown"}
                maps = read_maps({n: entries[key] / f"map_{n}.exr" for n in MAP_NAMES})  # float32: exact
            model = record.pop("model")
            yield GeneratedMaterial(request, maps, provenance(request, model, **record, cacheKey=key))


def check_cache_folder(out_root: str | os.PathLike) -> None:
    """Refuse (before any work) a cache folder that is a link, or holds links, leading outside the
    output root: the cache writes and replaces entries there."""
    root = Path(out_root).resolve()
    cache = Path(out_root) / CACHE_DIR
    inner = [cache, *cache.iterdir()] if cache.is_dir() and not cache.is_symlink() else [cache]
    for path in inner:
        if path.is_symlink() and not path.resolve().is_relative_to(root):
            raise OutputError(f"{printable(path)}: is a link to {printable(path.resolve())}, outside the output root; "
                              "the cache would write and replace files there: remove the link or give another --out",
                              refused=True)


def _readable_record(entry: Path) -> dict | None:
    """An entry's record.json where it is one (a regular file of a record's size, a JSON object
    naming the model); None for a missing, damaged or tampered one (the entry is made again)."""
    record = read_json(entry / "record.json", 1 << 16)
    return record if isinstance(record, dict) and isinstance(record.get("model"), str) else None


def _stage_entry(entry: Path, material) -> Path:
    """The entry written complete under a temporary name beside `entry` (this process's) -> its path."""
    for stale in entry.parent.glob(f".{entry.name}.*.tmp"):  # a killed writer's half entry
        if is_stale_temp(stale):
            shutil.rmtree(stale, ignore_errors=True)
    record = {name: material.provenance[name] for name in ("model", "backend", "dtype", "featureCache")
              if name in material.provenance}
    tmp = temp_path(entry)
    try:
        write_maps(material.maps, tmp, "map", fmt="exr32")
        (tmp / "record.json").write_text(json.dumps(record, sort_keys=True) + "\n")
    except BaseException:  # a full disk, a SIGTERM: no half entry left behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp


def _put_entry(staged: Path, entry: Path) -> None:
    """`staged` renamed to `entry`, replacing what is there (under the entry's lock)."""
    if entry.is_symlink() or entry.is_file():  # not an entry this cache wrote: only in the way
        entry.unlink()
    shutil.rmtree(entry, ignore_errors=True)
    os.replace(staged, entry)


