"""`matfuse-usd batch`: many scenes, on one machine or a farm, never the same work twice.

Generated maps are cached under OUT_ROOT/.cache (cache.py); a scene whose output already records
the same cache keys is skipped. Every file is written under a temporary name and renamed, cache entries are complete
folders renamed into place under a file lock, so processes can share OUT_ROOT and a killed run
leaves nothing partial: the next run picks up where it stopped.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing
import os
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NamedTuple

from pxr import Sdf
from tqdm.auto import tqdm

from .cache import CACHE_DIR, cache_key, cached_materials, check_cache_folder
from .delivery import Delivery
from .errors import MatfuseError, RequestError, Terminated, printable, raise_on_sigterm
from .job import JobOptions, picture_and_package, plan_job, use_threads
from .preview.registration import thumbnail_is_current
from .reports import SceneReport, check_report_path, write_report
from .textures import is_stale_temp
from .usd.output import check_output_dir, check_space, is_output_layer
from .usd.output_folder import OutputWriter
from .usd.scene import open_scene
from .usd.writer import needed_bytes

SCENE_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")


class Scene(NamedTuple):
    path: Path  # the scene file
    relative: str  # its path below the inputs' common folder (what --shard hashes)
    out: str  # its output folder below the output root


def discover(inputs: list[str], out_root: str | Path | None = None) -> list[Scene]:
    """Every input file and every scene found under input folders. Relative paths mirror the inputs
    below their common folder, so that scenes of the same name in different places never share an
    output folder; `scene.usda` and `scene.usdc` side by side get `scene_usda/` and `scene_usdc/`.
    The output root, and any folder that holds our outputs, is never searched."""
    skip = Path(out_root).absolute() if out_root else None
    found: dict[Path, Path] = {}  # scene -> the folder it is relative to
    for item in inputs:
        path = Path(item).absolute()
        if path.is_dir():
            for scene in sorted(path.rglob("*")):
                if scene.suffix.lower() in SCENE_EXTENSIONS and (scene.is_file() or scene.is_symlink()) \
                        and CACHE_DIR not in scene.parts and not _is_ours(scene, skip):
                    found.setdefault(scene, path)  # a dangling link is reported, not skipped
        elif not _is_ours(path, skip):
            found.setdefault(path.resolve() if path.exists() else path, path.parent)
    if not found:
        return []
    common = Path(os.path.commonpath([str(base) for base in found.values()]))
    one_base = len(set(found.values())) == 1
    relatives = {scene: scene.relative_to(base).as_posix() if one_base and base == common
                 else (base.relative_to(common) / scene.relative_to(base)).as_posix()
                 for scene, base in found.items()}
    stems = Counter(Path(r).with_suffix("").as_posix().lower() for r in relatives.values())
    scenes = []
    for scene, rel in relatives.items():
        out = Path(rel).with_suffix("")
        if stems[out.as_posix().lower()] > 1:
            out = out.with_name(f"{out.name}_{Path(rel).suffix[1:]}")
        scenes.append(Scene(scene, rel, out.as_posix()))
    return sorted(scenes, key=lambda s: s.relative)


def _is_ours(path: Path, out_root: Path | None) -> bool:
    """Inside the output root, or an output of ours (root or materials layer) wherever it is."""
    if out_root is not None and (path == out_root or out_root in path.parents):
        return True
    if path.suffix.lower() != ".usda" or not path.is_file():
        return False
    try:  # our layers open with customLayerData's matfuse dictionary: most scenes need no parse at all
        with open(path, "rb") as f:
            if b"dictionary matfuse = {" not in f.read(1 << 16):
                return False
    except OSError:
        return False
    return is_output_layer(path, role="any")


def in_shard(relative: str, shard: tuple[int, int]) -> bool:
    """Deterministic: a hash of the relative path, so N farm tasks cover the set exactly once."""
    index, count = shard
    return int(hashlib.sha256(relative.encode()).hexdigest()[:12], 16) % count == index


def output_dir(out_root: str | Path, scene_out: str) -> Path:
    return Path(out_root) / scene_out


# --- one scene ------------------------------------------------------------------------------
def process_scene(scene: Path, relative: str, out_root: str | Path, options: JobOptions, scene_out: str | None = None,
                  force: bool = False) -> SceneReport:
    """One scene of a batch into its folder under `out_root`: planned, skipped when up to date
    (unless `force`), its materials made (from the cache where it has them, unless `force`) and
    written as they come, then its thumbnail and usdz."""
    start = time.perf_counter()
    report = SceneReport(relative, "OK")
    out_dir = output_dir(out_root, scene_out or Path(relative).with_suffix("").as_posix())
    try:
        stage = open_scene(scene)
    except MatfuseError as err:
        return _done(report, "ERR", str(err), start)
    plan = plan_job(stage, options)
    report.errors = [str(e) for e in plan.errors]
    report.warnings = plan.warnings
    report.requests = len(plan.requests) + len(plan.errors)
    if not plan.requests:
        if plan.errors:
            return _done(report, "ERR", f"{len(plan.errors)} invalid request(s): {report.errors[0]}", start)
        return _done(report, "SKIP", "no requests", start)
    try:
        from .model.devices import model_dtype  # as weights_hash: torch only when a batch runs

        use_threads(options)  # the keys name the dtype the model will run in, settled at its thread count
        dtypes = {m: model_dtype(options.dtype, m, options.device, options.backend) for m in {r.model for r in plan.requests}}
        keys = [cache_key(r, r.model, options.feature_cache, dtypes[r.model]) for r in plan.requests]
    except MatfuseError as err:
        return _done(report, "ERR", str(err), start)
    except OSError as err:  # a request's file gone since it was read
        return _done(report, "ERR", f"{printable(err.filename or scene)}: unreadable: {err.strerror}", start)
    root = out_dir / f"{Path(scene).stem}.usda"
    if not force and not report.errors and _up_to_date(root, keys, options):
        report.materials = len(keys)
        report.outputs = [str(root)]
        return _done(report, "SKIP", "up to date", start)
    resolutions = [r.resolution for r in plan.requests]
    try:  # the outputs and, at most, a cache entry for each
        check_space(out_root, needed_bytes(resolutions, options.delivery) + sum(40 * r * r for r in resolutions))
    except MatfuseError as err:
        return _done(report, "ERR", str(err), start)

    _remove_temporaries(out_dir)
    written, counts = [], {"generated": 0}
    try:
        with contextlib.ExitStack() as stack:
            writer = None  # opened with the first material: a scene whose requests all fail gets no folder
            for item in cached_materials(plan.requests, keys, options, Path(out_root) / CACHE_DIR, plan.source, counts,
                                         force=force):
                if isinstance(item, RequestError):
                    report.errors.append(str(item))
                    continue
                writer = writer or stack.enter_context(OutputWriter(stage, out_dir, options.delivery))
                writer.add(item)  # its textures written now, its maps not kept
                written.append(item.provenance["cacheKey"])
            report.generated, report.cached = counts["generated"], len(written) - counts["generated"]
            if not written:
                return _done(report, "ERR", report.errors[0] if report.errors else "nothing generated", start)
            complete = len(written) == len(keys)  # only a complete output can be found up to date later
            output = writer.finish({"cacheKeys": " ".join(sorted(written))} if complete else {})
    except MatfuseError as err:
        return _done(report, "ERR", str(err), start)
    report.materials = len(written)
    report.outputs = [str(output.root_layer), str(output.materials_layer)]
    _picture_and_package(output, options, report)
    status = "ERR" if report.errors else "OK"
    return _done(report, status, f"{len(report.errors)} failed: {report.errors[0]}" if report.errors else "", start)


def _picture_and_package(output, options: JobOptions, report: SceneReport) -> None:
    """The thumbnail and the usdz of a written scene, as the options ask; recorded in `report`."""
    try:
        report.warnings += picture_and_package(output, options)
    except Exception as err:  # the materials are written; the scene fails, the batch goes on
        report.errors.append(f"thumbnail or usdz: {err}")
    report.outputs += [str(p) for p in (output.thumbnail, *output.extras) if p]


def _done(report: SceneReport, status: str, reason: str, start: float) -> SceneReport:
    report.status, report.reason = status, " ".join(reason.split())
    report.seconds = round(time.perf_counter() - start, 2)
    return report


def _up_to_date(root: Path, keys: list[str], options: JobOptions) -> bool:
    """Whether a past run left every output this run would write: the same cache keys in the root
    layer, and the thumbnail and usdz when asked for (a run killed after the root layer but before
    those must not be taken as complete)."""
    if not root.is_file():
        return False
    layer = Sdf.Layer.OpenAsAnonymous(str(root))
    recorded = dict(layer.customLayerData.get("matfuse", {})) if layer else {}
    if recorded.get("cacheKeys", "").split() != sorted(keys):
        return False
    if recorded.get("delivery", Delivery().signature()) != options.delivery.signature():
        return False
    if options.delivery.mtlx and not root.with_suffix(".mtlx").is_file():
        return False
    if options.delivery.gltf and not root.with_suffix(".glb").is_file():
        return False
    if options.thumbnail:
        if not thumbnail_is_current(root):
            return False
    if options.delivery.usdz:
        usdz = root.with_suffix(".usdz")
        if not usdz.is_file() or usdz.stat().st_mtime_ns < root.stat().st_mtime_ns:
            return False
    return True


def _remove_temporaries(folder: Path) -> None:
    """Leftovers of a run killed mid-write; another live process's temporaries are left alone."""
    if folder.is_dir():
        for tmp in folder.rglob(".*.tmp*"):
            if tmp.is_file() and is_stale_temp(tmp):
                tmp.unlink(missing_ok=True)


# --- many scenes ----------------------------------------------------------------------------
def _exit_with_parent(parent: int) -> None:
    """In each worker: exit as soon as the batch that started it is gone (killed, SIGTERMed by a
    scheduler), instead of writing on for nobody. Its half-written files are temporaries, removed
    by the next run. A SIGTERM of its own unwinds it as the command's does."""
    raise_on_sigterm()

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(143)
    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _worker_run(args):
    scene, relative, scene_out, out_root, options, force = args
    try:
        return process_scene(Path(scene), relative, out_root, options, scene_out, force)
    except Exception as err:  # never lose the other scenes to one unexpected failure
        return SceneReport(relative, "ERR", f"{type(err).__name__}: {err}")


def _pool_task(args):
    """_worker_run in a pool worker: a SIGTERM or Ctrl-C ends the worker once the scene's unfinished
    files are removed (concurrent.futures would catch it and hand the worker the next scene)."""
    try:
        return _worker_run(args)
    except Terminated:
        os._exit(143)
    except KeyboardInterrupt:
        os._exit(130)


def run_batch(inputs: list[str], out_root: str | Path, options: JobOptions = JobOptions(), *, force: bool = False,
              jobs: int = 1, shard: tuple[int, int] = (0, 1), report_path: str | None = None,
              out=sys.stdout) -> list[SceneReport]:
    """Every scene of `inputs` (files, folders searched) in this shard into its folder under
    `out_root`, `jobs` at a time; `force` regenerates what is cached or up to date. A line per
    scene on `out`. Raises OutputError before any scene is processed when the output root or the
    report cannot be written."""
    check_output_dir(out_root)
    check_cache_folder(out_root)
    if report_path:
        check_report_path(Path(report_path))
    scenes = [s for s in discover(inputs, out_root) if in_shard(s.relative, shard)]
    reports = []
    tasks = [(str(s.path), s.relative, s.out, str(out_root), options, force) for s in scenes]
    bar = tqdm(total=len(tasks), desc="scenes", unit="scene", disable=not out.isatty(), leave=False)
    if jobs > 1:
        pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_exit_with_parent, initargs=(os.getpid(),))
        try:
            for report in pool.map(_pool_task, tasks):
                reports.append(report)
                bar.write(report.line()) if out.isatty() else print(report.line(), file=out, flush=True)
                bar.update()
        except BaseException:  # SIGTERM or Ctrl-C: the workers stop too, each removing its unfinished files
            for worker in multiprocessing.active_children():
                worker.terminate()
            pool.shutdown(cancel_futures=True)  # quick: the workers are ending
            raise
        pool.shutdown()
    else:
        for task in tasks:
            report = _worker_run(task)
            reports.append(report)
            bar.write(report.line()) if out.isatty() else print(report.line(), file=out, flush=True)
            bar.update()
    bar.close()
    counts = {s: sum(r.status == s for r in reports) for s in ("OK", "SKIP", "ERR")}
    print(f"{len(reports)} scenes: {counts['OK']} OK, {counts['SKIP']} skipped, {counts['ERR']} failed", file=out)
    if report_path:
        write_report(reports, report_path)
    return reports
