"""`matfuse-usd batch` on real files and real processes."""

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys

import pytest

from matfuse_usd.batch import discover, in_shard

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def make_library(root):
    """Good scenes, a scene with one bad request among good ones, a non-USD file, an unreadable one, an empty folder."""
    (root / "empty").mkdir(parents=True)
    for rel in ("props/crate.usda", "sets/yard.usda"):
        dst = root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(EXAMPLES / "scene.usda", dst)
        for sub in ("requests", "materials"):
            if not (dst.parent / sub).exists():
                shutil.copytree(EXAMPLES / sub, dst.parent / sub)
    (root / "sets" / "yard.usda").write_text((root / "sets" / "yard.usda").read_text().replace("seed = 7", "seed = 11"))
    bad = (root / "props" / "crate.usda").read_text().replace("int matfuse:seed = 1", "int matfuse:seed = 1\n        int matfuse:resolution = 100")
    (root / "props" / "mixed.usda").write_text(bad)
    (root / "notes.usda").write_text("this is not USD\n")
    (root / "gone.usda").symlink_to(root / "deleted-long-ago.usda")  # unreadable: its target is missing
    return root


def copies_of_example(lib, count, first_seed=None):
    """`count` copies of the example scene (s0.usda, ...) sharing its request files; optional distinct seeds."""
    for i in range(count):
        dst = lib / f"s{i}.usda"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(EXAMPLES / "scene.usda", dst)
        if first_seed is not None:
            dst.write_text(dst.read_text().replace("seed = 7", f"seed = {first_seed + i}"))
    for sub in ("requests", "materials"):
        shutil.copytree(EXAMPLES / sub, lib / sub)
    return lib


def batch(*args, **kw):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "batch", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, **kw)


def tree_digest(root, skip=None):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and ".cache" not in p.parts and p.suffix not in (".json", skip)}


def assert_same_outputs(out, reference, skip=None):
    """Every output file byte-identical to the reference's, except thumbnails, compared by pixels:
    their bytes once differed between two runs on a loaded CI machine (cause not found: repeated
    renders in one process and across processes are identical here), so a small tolerance."""
    import numpy as np

    from matfuse_usd.textures import read_image
    ours, theirs = tree_digest(out, skip), tree_digest(reference, skip)
    assert ours.keys() == theirs.keys()
    thumbnails = [k for k in ours if k.endswith("thumbnail.png")]
    assert {k: v for k, v in ours.items() if k not in thumbnails} == {k: v for k, v in theirs.items() if k not in thumbnails}
    for k in thumbnails:
        a, b = read_image(out / k), read_image(reference / k)
        assert a.shape == b.shape and np.abs(a - b).mean() < 2 / 255, (k, float(np.abs(a - b).mean()))


def statuses(stdout):
    return {line.split()[1].rstrip(":"): line.split()[0] for line in stdout.splitlines()
            if line[:4].strip() in ("OK", "SKIP", "ERR")}


@pytest.fixture
def library(tmp_path):
    """The library folder."""
    return make_library(tmp_path / "lib")


def test_mixed_folder_statuses_report_and_rerun(library, tmp_path, tiny_model):
    out = tmp_path / "out"
    run = batch(library, "--out", out, "--model", tiny_model, "--steps", "2", "--report", tmp_path / "r.json")
    assert run.returncode == 1, run.stderr[-2000:]
    st = statuses(run.stdout)
    assert st == {"props/crate.usda": "OK", "sets/yard.usda": "OK", "props/mixed.usda": "ERR", "notes.usda": "ERR",
                  "gone.usda": "ERR"}
    assert "5 scenes: 2 OK, 0 skipped, 3 failed" in run.stdout
    report = {r["scene"]: r for r in json.loads((tmp_path / "r.json").read_text())}
    assert report["props/mixed.usda"]["materials"] == 5 and len(report["props/mixed.usda"]["errors"]) == 1
    assert "matfuse:resolution" in report["props/mixed.usda"]["errors"][0]
    assert (out / "props" / "crate" / "crate.usda").is_file() and (out / "props" / "crate" / "crate_thumbnail.png").is_file()
    assert (out / "props" / "mixed" / "mixed.usda").is_file()  # its good requests were still written
    first = tree_digest(out)

    again = batch(library, "--out", out, "--model", tiny_model, "--steps", "2")
    st = statuses(again.stdout)
    assert st["props/crate.usda"] == "SKIP" and st["sets/yard.usda"] == "SKIP"
    assert tree_digest(out) == first  # nothing new written

    # Editing one request regenerates that request alone.
    scene = library / "sets" / "yard.usda"
    scene.write_text(scene.read_text().replace('"old wooden planks"', '"new oak planks"'))
    edited = batch(library, "--out", out, "--model", tiny_model, "--steps", "2")
    assert "yard.usda (6 materials, 1 generated, 5 cached" in edited.stdout


def test_usage_errors_exit_2(tmp_path):
    assert batch(tmp_path, "--out", tmp_path / "o", "--shard", "3/2").returncode == 2
    assert batch("--out", tmp_path / "o").returncode == 2


def test_shards_cover_every_scene_once(library):
    scenes = [scene.relative for scene in discover([str(library)])]
    for n in (2, 3):
        shares = [[rel for rel in scenes if in_shard(rel, (i, n))] for i in range(n)]
        assert sorted(sum(shares, [])) == sorted(scenes)


def test_killed_batches_end_identical_to_an_uninterrupted_run(tmp_path, tiny_model):
    """Killed (SIGKILL) at chosen file writes: into the cache, the textures, the thumbnail, the second
    scene's cache (kills in the layers, written by the same OutputWriter, are generate's test)."""
    lib = copies_of_example(tmp_path / "lib", 2, first_seed=20)
    args = ["--model", tiny_model, "--steps", "1", "--resolution", "64", "--thumbnail-size", "64"]
    reference = tmp_path / "reference"
    assert batch(lib, "--out", reference, *args).returncode == 0
    # The writes of s0: 6 cache entries of 4 maps, 24 textures, its two layers, its thumbnail; then s1.
    for phase, hit in ((2, r"\.cache/"), (30, r"s0/textures/"), (51, r"s0_thumbnail\.png"), (53, r"\.cache/")):
        out = tmp_path / f"killed{phase}"
        killed = batch(lib, "--out", out, *args, env={**os.environ, "MATFUSE_FAULT_AT": f"{phase}:kill"})
        assert killed.returncode == -signal.SIGKILL  # the kill happened, at the write meant
        assert re.search(rf"MATFUSE_FAULT_AT {phase}:kill: .*{hit}", killed.stderr), killed.stderr[-500:]
        assert batch(lib, "--out", out, *args).returncode == 0
        assert_same_outputs(out, reference)
        assert not [p for p in out.rglob("*.tmp*")]  # the dead run's temporaries are gone


def test_run_killed_before_its_thumbnail_or_usdz_is_not_up_to_date(tmp_path, tiny_model):
    from pxr import Sdf
    # The state a kill leaves between the root layer and the thumbnail: a batch without thumbnails
    # wrote root layers with complete cache keys; a batch asking for thumbnails and usdz must finish them.
    lib = copies_of_example(tmp_path / "lib", 1, first_seed=60)
    args = ["--model", tiny_model, "--steps", "2", "--resolution", "64"]
    reference = tmp_path / "reference"
    assert batch(lib, "--out", reference, *args, "--usdz").returncode == 0
    out = tmp_path / "resumed"
    assert batch(lib, "--out", out, *args, "--no-thumbnail").returncode == 0
    assert not (out / "s0" / "s0_thumbnail.png").exists()
    resumed = batch(lib, "--out", out, *args, "--usdz")
    assert resumed.returncode == 0 and statuses(resumed.stdout) == {"s0.usda": "OK"}
    usdz_files = lambda root: sorted(Sdf.ZipFile.Open(str(root / "s0" / "s0.usdz")).GetFileNames())
    assert_same_outputs(out, reference, skip=".usdz")  # zip entries carry times: the usdz by its file list
    assert usdz_files(out) == usdz_files(reference)
    again = batch(lib, "--out", out, *args, "--usdz")
    assert statuses(again.stdout) == {"s0.usda": "SKIP"}


def test_two_processes_share_one_output_root(tmp_path, tiny_model):
    lib = copies_of_example(tmp_path / "lib", 2)
    out = tmp_path / "shared"
    cmd = [sys.executable, "-m", "matfuse_usd.cli", "batch", str(lib), "--out", str(out), "--model", str(tiny_model),
           "--steps", "2", "--resolution", "64", "--no-thumbnail"]
    procs = [subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [p.communicate() for p in procs]
    assert all(p.returncode == 0 for p in procs), results
    reference = tmp_path / "reference"
    assert batch(lib, "--out", reference, "--model", tiny_model, "--steps", "2", "--resolution", "64",
                 "--no-thumbnail").returncode == 0
    assert tree_digest(out) == tree_digest(reference)


def test_cache_keys_name_the_dtype_the_model_runs_in_at_the_jobs_thread_count(tmp_path, tiny_model):
    """A farm task runs the model at --threads; `auto`'s dtype probe is kept per thread count. Keys
    settled at torch's default count named another dtype than the maps were made in, so the scenes
    after the first model load were never up to date and shared no entry with the first."""
    from pxr import Sdf

    from matfuse_usd.model import devices
    if devices.cpu_has_bf16() is False:
        pytest.skip("without bf16 instructions auto picks fp32 whatever a probe says")
    probes = tmp_path / "probes"
    probes.mkdir(mode=0o700)
    # Records as a loaded machine can measure them: bf16 not worth it at 2 threads, worth it at 1.
    (probes / devices.PROBE_NAME).write_text(json.dumps({
        devices.probe_key(2): {"fp32_ms": 10.0, "bf16_ms": 9.0, "bf16": False},
        devices.probe_key(1): {"fp32_ms": 20.0, "bf16_ms": 9.0, "bf16": True}}))
    lib, out = copies_of_example(tmp_path / "lib", 2, first_seed=60), tmp_path / "out"
    env = {**os.environ, "MATFUSE_CACHE_DIR": str(probes), "OMP_NUM_THREADS": "2"}  # torch's default: 2
    args = [lib, "--out", out, "--model", tiny_model, "--threads", "1", "--steps", "1", "--resolution", "32",
            "--no-thumbnail", "--backend", "eager"]
    first = batch(*args, env=env)
    assert statuses(first.stdout) == {"s0.usda": "OK", "s1.usda": "OK"}, first.stderr[-2000:]
    records = [json.loads(p.read_text()) for p in (out / ".cache").glob("*/*/record.json")]
    assert {r["dtype"] for r in records} == {"bf16"}
    keys = [set(Sdf.Layer.FindOrOpen(str(out / s / f"{s}.usda")).customLayerData["matfuse"]["cacheKeys"].split())
            for s in ("s0", "s1")]
    assert len(keys[0] & keys[1]) == 5  # the example's requests but the seeded one
    assert len(records) == 7
    again = batch(*args, env=env)
    assert statuses(again.stdout) == {"s0.usda": "SKIP", "s1.usda": "SKIP"}, again.stdout


def test_usdz_delivery(tmp_path, tiny_model):
    from pxr import Sdf, Usd, UsdShade
    lib = tmp_path / "lib"
    shutil.copytree(EXAMPLES, lib, ignore=shutil.ignore_patterns("*.py"))
    run = batch(lib / "scene.usda", "--out", tmp_path / "out", "--model", tiny_model, "--steps", "2",
                "--resolution", "64", "--usdz", "--no-thumbnail")
    assert run.returncode == 0, run.stderr[-2000:]
    package = tmp_path / "out" / "scene" / "scene.usdz"
    names = Sdf.ZipFile.Open(str(package)).GetFileNames()
    assert any(re.search(r"Floor_diffuse\.[0-9a-f]{8}\.png$", n) for n in names)
    assert any(re.search(r"\.materials\.[0-9a-f]{8}\.usda$", n) for n in names)
    stage = Usd.Stage.Open(str(package))
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Floor")).ComputeBoundMaterial()
    assert material.GetPath() == "/World/Looks/Floor"


def test_jobs_run_scenes_in_parallel_processes(tmp_path, tiny_model):
    lib = copies_of_example(tmp_path / "lib", 2, first_seed=40)
    args = ["--model", tiny_model, "--steps", "2", "--resolution", "64", "--no-thumbnail"]
    parallel = batch(lib, "--out", tmp_path / "parallel", "--jobs", "2", *args)
    assert parallel.returncode == 0, parallel.stderr[-2000:]
    assert statuses(parallel.stdout) == {"s0.usda": "OK", "s1.usda": "OK"}
    assert batch(lib, "--out", tmp_path / "serial", *args).returncode == 0
    assert_same_up_to_rounding(tmp_path / "parallel", tmp_path / "serial")


def assert_same_up_to_rounding(out, reference):
    """The same files, their texts alike but for content-hash names, images within one 8-bit level.
    Scenes that share requests round apart where they run: one process makes the second scene's
    remaining request alone, in parallel it is batched with the scene's others on the UNet (the
    same class of difference as another backend's, which the cache key also leaves out)."""
    import numpy as np

    from matfuse_usd.textures import read_image
    unhashed = lambda text: re.sub(r"\.[0-9a-f]{8}\.", ".#.", text)  # noqa: E731
    files = {unhashed(p.relative_to(root).as_posix()): p for root in (out,) for p in root.rglob("*")
             if p.is_file() and ".cache" not in p.parts}
    others = {unhashed(p.relative_to(reference).as_posix()): p for p in reference.rglob("*")
              if p.is_file() and ".cache" not in p.parts}
    assert files.keys() == others.keys()
    for name, path in files.items():
        if path.suffix == ".png":
            assert np.abs(read_image(path) - read_image(others[name])).max() <= 1 / 255 + 1e-6, name
        elif path.suffix != ".json":
            assert unhashed(path.read_text()) == unhashed(others[name].read_text()), name


def test_a_new_delivery_rewrites_from_the_cache_and_is_then_up_to_date(tmp_path, tiny_model):
    lib = copies_of_example(tmp_path / "lib", 1, first_seed=80)
    args = ["--out", tmp_path / "out", "--model", tiny_model, "--steps", "2", "--resolution", "64", "--no-thumbnail"]
    assert batch(lib, *args).returncode == 0
    delivered = batch(lib, *args, "--mtlx", "--gltf", "--workflow", "metallic")
    assert delivered.returncode == 0 and statuses(delivered.stdout) == {"s0.usda": "OK"}, delivered.stderr[-2000:]
    assert "0 generated" in delivered.stdout  # the maps came from the cache: only their files changed
    scene = tmp_path / "out" / "s0"
    assert (scene / "s0.mtlx").is_file() and (scene / "s0.glb").is_file()
    assert any((scene / "textures").glob("Floor_metallic.*.png"))
    assert not any((scene / "textures").glob("Floor_specular.*.png"))  # the specular run's files collected
    again = batch(lib, *args, "--mtlx", "--gltf", "--workflow", "metallic")
    assert statuses(again.stdout) == {"s0.usda": "SKIP"}


def test_a_scene_without_meshes_is_done_without_a_thumbnail(tmp_path, tiny_model):
    """Material requests on a Scope (a material library with nothing to picture): the materials are
    written, the missing picture is a warning and recorded, and a rerun finds the output complete."""
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "swatches.usda").write_text('#usda 1.0\n(\n    defaultPrim = "Library"\n)\n\ndef Scope "Library"\n{\n'
                                       '    def Scope "Moss" (\n        prepend apiSchemas = ["MatFuseRequestAPI"]\n'
                                       '    )\n    {\n        string matfuse:prompt = "moss"\n    }\n}\n')
    out = tmp_path / "out"
    first = batch(lib, "--out", out, "--model", tiny_model, "--steps", "2", "--report", tmp_path / "r.json")
    assert first.returncode == 0 and statuses(first.stdout) == {"swatches.usda": "OK"}, first.stdout + first.stderr
    assert "1 generated, 0 cached, 1 warning," in first.stdout
    (report,) = json.loads((tmp_path / "r.json").read_text())
    assert report["materials"] == 1 and not report["errors"]
    assert any("thumbnail skipped" in w and "no renderable geometry" in w for w in report["warnings"])
    assert not (out / "swatches" / "swatches_thumbnail.png").exists()
    again = batch(lib, "--out", out, "--model", tiny_model, "--steps", "2")
    assert again.returncode == 0 and statuses(again.stdout) == {"swatches.usda": "SKIP"}, again.stdout


HOLD_LOCK = """
import sys
from filelock import FileLock
lock = FileLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
sys.stdin.read()  # until the test closes it
lock.release()
"""


def test_no_cache_lock_is_held_while_the_model_runs(tmp_path, tiny_model):
    """Another process holding an entry's lock (reading it, say) does not stop this one from making
    the entry: it is made and staged beside its place, and only put in place once the lock is free."""
    import time

    from matfuse_usd.cache import CACHE_DIR, cache_key
    from matfuse_usd.job import JobOptions, plan_job
    from matfuse_usd.model.devices import resolve_dtype
    from matfuse_usd.usd.scene import open_scene

    lib = copies_of_example(tmp_path / "lib", 1)
    out = tmp_path / "out"
    args = ["--model", tiny_model, "--steps", "1", "--resolution", "32", "--no-thumbnail"]
    first = plan_job(open_scene(lib / "s0.usda"), JobOptions(model=str(tiny_model), steps=1, resolution=32)).requests[0]
    key = cache_key(first, first.model, dtype=resolve_dtype("auto"))  # the batch's default
    entry = out / CACHE_DIR / key[:2] / key
    entry.parent.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, f"{entry}.lock"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    run = None
    try:
        assert holder.stdout.readline().strip() == "held"
        run = subprocess.Popen([sys.executable, "-m", "matfuse_usd.cli", "batch", str(lib), "--out", str(out),
                                *map(str, args)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 240
        staged = []
        while not staged and time.monotonic() < deadline and run.poll() is None:
            staged = [p for p in entry.parent.glob(f".{key}.*.tmp") if (p / "record.json").is_file()]
            time.sleep(0.2)
        assert staged, "the entry was not made while its lock was held elsewhere"
        assert run.poll() is None and not entry.exists()  # it waits to put it in place
    except BaseException:
        if run:
            run.kill()
        raise
    finally:
        holder.communicate("")
    stdout, stderr = run.communicate(timeout=600)
    assert run.returncode == 0, stderr[-2000:]
    assert (entry / "record.json").is_file() and not list(entry.parent.glob(f".{key}.*.tmp"))


def test_a_cache_linked_outside_the_root_is_refused_and_a_tampered_record_is_made_again(tmp_path, tiny_model):
    lib = copies_of_example(tmp_path / "lib", 1, first_seed=90)
    out = tmp_path / "out"
    args = ["--out", out, "--model", tiny_model, "--steps", "1", "--resolution", "32", "--no-thumbnail"]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("someone's")
    out.mkdir()
    (out / ".cache").symlink_to(elsewhere)
    linked = batch(lib, *args, "--force", timeout=600)
    assert linked.returncode == 2 and "outside the output root" in linked.stderr, linked.stderr[-2000:]
    assert [p.name for p in elsewhere.iterdir()] == ["keep.txt"]
    (out / ".cache").unlink()

    assert batch(lib, *args, timeout=600).returncode == 0
    records = list((out / ".cache").glob("*/*/record.json"))
    assert records
    for record in records:
        record.write_text("{tampered")
    shutil.rmtree(out / "s0")  # the scene to make again, from its cache entries
    again = batch(lib, *args, timeout=600)
    assert again.returncode == 0 and statuses(again.stdout) == {"s0.usda": "OK"}, again.stdout + again.stderr[-2000:]
    assert f"{len(records)} generated" in again.stdout, again.stdout  # the tampered entries made again
    assert all(json.loads(r.read_text())["model"] for r in records)
