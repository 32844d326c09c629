"""Nothing the user did not give us is written, replaced or deleted; no input hangs or aborts a host.

Each case here once went wrong: a folder named after a material replaced, a linked textures folder
written through, a user's own .glb deleted, a report written over a scene, a picture over a
texture, a FIFO that hung a run, a null stage that aborted the process.
"""

import hashlib
import os
import subprocess
import sys
import threading

import pytest
from pxr import Sdf, Usd

from matfuse_usd.delivery import Delivery
from matfuse_usd.delivery.export import export_library
from matfuse_usd.errors import OutputError
from matfuse_usd.textures import read_maps
from matfuse_usd.usd.output import collect_garbage
from matfuse_usd.usd.reader import read_requests
from matfuse_usd.usd.scene import open_scene
from matfuse_usd.usd.output_folder import write_output
from matfuse_usd.usd.writer import GeneratedMaterial

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

BRICKS = EXAMPLES / "materials" / "bricks"


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def refused(run, *words):
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


def digests(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def delivered(scene, out, delivery=Delivery()):
    """The example scene written to `out` with the bricks maps for every request (no model)."""
    stage = open_scene(scene)
    bricks = read_maps(BRICKS)
    materials = [GeneratedMaterial(r, bricks, {"model": "test"}) for r in read_requests(stage).requests]
    return write_output(stage, out, materials, delivery)


# --- export ----------------------------------------------------------------------------------------
def test_export_replaces_only_its_own_folders(example_scene, tmp_path):
    output = delivered(example_scene, tmp_path / "out")
    first = export_library(output.root_layer, tmp_path / "lib")
    names = sorted(p.name for p in first)
    assert export_library(output.root_layer, tmp_path / "lib") == first  # a previous export is replaced

    theirs = tmp_path / "theirs"
    (theirs / names[0]).mkdir(parents=True)
    (theirs / names[0] / "notes.txt").write_text("the user's own")
    with pytest.raises(OutputError, match="is not a material exported by matfuse-usd") as err:
        export_library(output.root_layer, theirs)
    assert err.value.refused
    assert sorted(p.name for p in theirs.iterdir()) == [names[0]]  # refused before anything was written
    assert (theirs / names[0] / "notes.txt").read_text() == "the user's own"


def test_a_planted_record_or_an_edited_export_is_refused_and_added_files_stay(example_scene, tmp_path):
    """A folder is a previous export only when our record lists every file of ours with its size and
    hash as it still is; a re-export keeps the files someone added."""
    import json
    output = delivered(example_scene, tmp_path / "out")
    first = export_library(output.root_layer, tmp_path / "lib")
    name = first[0].name
    planted = tmp_path / "planted" / name  # a user's folder with a record naming the material
    planted.mkdir(parents=True)
    (planted / "diffuse.png").write_bytes(b"the user's painting")
    (planted / "material.json").write_text(json.dumps({"exporter": "matfuse-usd", "name": name,
                                                       "files": {"diffuse": "diffuse.png"}}))
    with pytest.raises(OutputError, match="is not a material exported by matfuse-usd"):
        export_library(output.root_layer, tmp_path / "planted")
    assert (planted / "diffuse.png").read_bytes() == b"the user's painting"

    folder = first[0]  # an artist adds a height map and references to an exported folder
    (folder / "height.png").write_bytes(b"hand-painted")
    (folder / "refs").mkdir()
    (folder / "refs" / "photo.jpg").write_bytes(b"reference")
    assert export_library(output.root_layer, tmp_path / "lib") == first
    assert (folder / "height.png").read_bytes() == b"hand-painted"
    assert (folder / "refs" / "photo.jpg").read_bytes() == b"reference"
    assert (folder / "diffuse.png").is_file() and (folder / "material.json").is_file()

    (folder / "roughness.png").write_bytes(b"edited since")  # one of ours, changed: refused, nothing replaced
    before = digests(folder)
    with pytest.raises(OutputError, match="changed since"):
        export_library(output.root_layer, tmp_path / "lib")
    assert digests(folder) == before


def test_export_into_the_output_never_replaces_its_textures(tmp_path):
    """A Mesh named `textures` exported into the output folder itself."""
    scene = tmp_path / "shot.usda"
    scene.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{\n    def Mesh "textures" (\n'
                     '        prepend apiSchemas = ["MatFuseRequestAPI"]\n    )\n    {\n'
                     '        string matfuse:prompt = "slate"\n    }\n}\n')
    out = tmp_path / "out"
    output = delivered(scene, out)
    before = digests(out / "textures")
    run = cli("export", output.root_layer, "--to", out)
    refused(run, "textures", "not a material exported by matfuse-usd")
    assert digests(out / "textures") == before


# --- links and the user's own files in --out -------------------------------------------------------
def test_a_textures_folder_linked_outside_the_output_is_refused(example_scene, tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    (store / "keep_diffuse.0123abcd.png").write_bytes(b"another output's texture")
    out = tmp_path / "out"
    out.mkdir()
    (out / "textures").symlink_to(store)
    with pytest.raises(OutputError, match="outside the output folder") as err:
        delivered(example_scene, out)
    assert err.value.refused and [p.name for p in store.iterdir()] == ["keep_diffuse.0123abcd.png"]


def test_the_users_own_glb_and_mtlx_stay_and_ours_go(example_scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "scene.glb").write_bytes(b"glTF the user's own binary")
    (out / "scene.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.39"/>\n')
    delivered(example_scene, out)
    assert (out / "scene.glb").read_bytes() == b"glTF the user's own binary"
    assert "materialx" in (out / "scene.mtlx").read_text()

    other = tmp_path / "other"
    delivered(example_scene, other, Delivery(mtlx=True, gltf=True))
    assert (other / "scene.glb").is_file() and (other / "scene.mtlx").is_file()
    delivered(example_scene, other)  # ours, and no longer delivered: removed with the textures they name
    assert not (other / "scene.glb").exists() and not (other / "scene.mtlx").exists()


# --- reports and pictures --------------------------------------------------------------------------
def test_batch_report_never_replaces_a_scene_a_layer_or_a_folder(example_scene, tmp_path, tiny_model):
    out = tmp_path / "out"
    output = delivered(example_scene, out / "scene")
    source_bytes, root_bytes = example_scene.read_bytes(), output.root_layer.read_bytes()
    args = ["--out", out, "--model", tiny_model, "--steps", "1", "--no-thumbnail"]
    refused(cli("batch", example_scene, *args, "--report", example_scene), "scene.usda", "not a batch report")
    refused(cli("batch", example_scene, *args, "--report", output.root_layer), "not a batch report")
    refused(cli("batch", example_scene, *args, "--report", tmp_path), "is a folder")
    assert example_scene.read_bytes() == source_bytes and output.root_layer.read_bytes() == root_bytes


def test_pictures_never_overwrite_what_the_scene_uses(example_scene, tmp_path):
    photo = example_scene.parent / "requests" / "photo.png"
    before = photo.read_bytes()
    refused(cli("thumbnail", example_scene, "--out", photo, "--size", "32"), "photo.png", "uses")
    output = delivered(example_scene, tmp_path / "out")
    texture = next((tmp_path / "out" / "textures").iterdir())
    texture_bytes = texture.read_bytes()
    refused(cli("preview", output.root_layer, "--out", texture), texture.name, "uses")
    refused(cli("thumbnail", output.root_layer, "--out", tmp_path / "out", "--size", "32"), "is a folder")
    assert photo.read_bytes() == before and texture.read_bytes() == texture_bytes


def test_an_outputs_thumbnail_stays_inside_it(example_scene, tmp_path):
    output = delivered(example_scene, tmp_path / "out")
    refused(cli("thumbnail", output.root_layer, "--out", tmp_path / "thumb.png", "--size", "32"),
            "outside the output folder", "scene_thumbnail.png")
    assert not (tmp_path / "thumb.png").exists()
    inside = tmp_path / "out" / "scene_thumbnail.png"
    run = cli("thumbnail", output.root_layer, "--out", inside, "--size", "32")
    assert run.returncode == 0, run.stderr
    again = cli("thumbnail", output.root_layer, "--out", inside, "--size", "32")  # its own picture: replaced
    assert again.returncode == 0, again.stderr
    moved = tmp_path / "moved"
    os.rename(tmp_path / "out", moved)
    stage = Usd.Stage.Open(str(moved / "scene.usda"))
    image = dict(stage.GetDefaultPrim().GetAssetInfo())["previews"]["thumbnails"]["default"]["defaultImage"]
    assert image.path == "./scene_thumbnail.png" and (moved / "scene_thumbnail.png").is_file()


# --- inputs that would block for ever (more in test_model_folder_files.py) -------------------------
def test_a_fifo_named_like_a_layer_in_the_output_does_not_block_the_cleanup(example_scene, tmp_path):
    out = tmp_path / "out"
    delivered(example_scene, out)
    fifo = out / "someone.usda"
    os.mkfifo(fifo)
    worker = threading.Thread(target=collect_garbage, args=(out, set()), daemon=True)
    worker.start()
    worker.join(timeout=60)
    if worker.is_alive():  # release the blocked open before failing
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    assert not worker.is_alive(), "collect_garbage blocked on a FIFO"


# --- hosts ----------------------------------------------------------------------------------------
def test_a_null_stage_is_an_error_not_an_abort():
    code = ("from matfuse_usd import hooks\nfrom matfuse_usd.usd.reader import read_requests\n"
            "for call in (lambda: read_requests(None), lambda: hooks.validate(None)):\n"
            "    try:\n        call()\n    except TypeError as err:\n        print('refused:', err)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 0 and run.stdout.count("refused:") == 2, run.stdout + run.stderr
    assert "must be an open Usd.Stage, not NoneType" in run.stdout
    with pytest.raises(TypeError, match="read_requests"):
        read_requests(None)


def test_opening_a_stage_leaves_the_hosts_stderr_alone(capfd, monkeypatch):
    """A host's other threads keep printing while a stage opens; a host without sys.stderr works too."""
    stop, written = threading.Event(), []

    def chatter():
        while not stop.is_set():
            os.write(2, b"host line\n")
            written.append(1)
    thread = threading.Thread(target=chatter)
    thread.start()
    try:
        for _ in range(20):
            open_scene(EXAMPLES / "scene.usda")
    finally:
        stop.set()
        thread.join()
    assert capfd.readouterr().err.count("host line") == len(written) > 0
    monkeypatch.setattr(sys, "stderr", None)
    assert open_scene(EXAMPLES / "scene.usda")


def test_a_request_authored_only_as_time_samples_is_named(tmp_path):
    layer = tmp_path / "anim.usda"
    layer.write_text('#usda 1.0\ndef Mesh "Box" (\n    prepend apiSchemas = ["MatFuseRequestAPI"]\n)\n{\n'
                     '    string matfuse:prompt.timeSamples = {\n        1: "oak",\n    }\n}\n')
    (err,) = read_requests(open_scene(layer)).errors
    assert err.attribute == "matfuse:prompt" and "only as time samples" in str(err) and str(layer) in str(err)


# --- more hostile cases -----------------------------------------------------------------------------
def test_batch_prints_scene_names_escaped(tmp_path, tiny_model):
    lib = tmp_path / "lib"
    lib.mkdir()
    forged = lib / "x.usda\nOK   fake.usda (1 materials)\x1b[2J.usda"
    forged.write_text("#usda 1.0\n")
    run = cli("batch", lib, "--out", tmp_path / "out", "--model", tiny_model, "--no-thumbnail")
    lines = run.stdout.splitlines()
    assert not any(line.startswith("OK   fake.usda") for line in lines) and "\x1b" not in run.stdout, run.stdout
    assert any("\\n" in line and "\\x1b" in line for line in lines), run.stdout


def test_hooks_write_well_formed_materialx_whatever_the_texture_folder(example_scene, tmp_path, tiny_model):
    from xml.etree import ElementTree

    from matfuse_usd import hooks
    stage = open_scene(example_scene)
    layer = Sdf.Layer.CreateNew(str(tmp_path / "shot" / "looks.usda"))
    options = hooks.JobOptions(model=str(tiny_model), steps=1, resolution=32, thumbnail=False, delivery={"mtlx": True})
    result = hooks.process(stage, layer, options, texture_dir=str(tmp_path / "shot" / "te<x>&"))
    layer.Save()
    assert result.mtlx and not result.errors
    files = [e.get("value") for e in ElementTree.parse(result.mtlx).iter("input") if e.get("type") == "filename"]
    assert files and all("te<x>&" in f for f in files)


def test_threads_sharing_a_pipeline_get_their_own_maps(tiny_model):
    import numpy as np

    from matfuse_usd.model.pipeline import MatFusePipeline
    from matfuse_usd.request import MaterialRequest
    pipe = MatFusePipeline.from_pretrained(str(tiny_model), device="cpu", backend="eager")
    requests = [MaterialRequest(prompt="slate", seed=1, resolution=64, steps=3, tileable=True),
                MaterialRequest(prompt="oak", seed=2, resolution=64, steps=3, tileable=False)]
    alone = [pipe(r, progress=False) for r in requests]
    results = {}

    def work(i):
        results[i] = [pipe(requests[i % 2], progress=False) for _ in range(4)]
    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, made in results.items():
        for maps in made:
            assert np.array_equal(maps.normal, alone[i % 2].normal), i


def _children(pid):
    found = []
    for stat in os.listdir("/proc"):
        if stat.isdigit():
            try:
                fields = open(f"/proc/{stat}/stat").read().rsplit(")", 1)[1].split()
                cmd = open(f"/proc/{stat}/cmdline", "rb").read()
            except OSError:
                continue
            if int(fields[1]) == pid and b"spawn_main" in cmd and b"resource_tracker" not in cmd:
                found.append(int(stat))
    return found


def _running(pids):
    """Those of `pids` still running (a zombie waiting for its reaper has stopped)."""
    alive = []
    for pid in pids:
        try:
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state not in ("Z", "X"):
            alive.append(pid)
    return alive


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="finds the workers through /proc")
def test_batch_workers_exit_with_a_killed_parent(tmp_path, tiny_model):
    import shutil
    import signal
    import time
    lib = tmp_path / "lib"
    lib.mkdir()
    for sub in ("requests", "materials"):
        shutil.copytree(EXAMPLES / sub, lib / sub)
    for i in range(6):
        (lib / f"s{i}.usda").write_text((EXAMPLES / "scene.usda").read_text().replace("seed = 7", f"seed = {i + 20}"))
    parent = subprocess.Popen([sys.executable, "-m", "matfuse_usd.cli", "batch", lib, "--out", tmp_path / "out",
                               "--model", tiny_model, "--steps", "200", "--jobs", "2", "--no-thumbnail"],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(workers := _children(parent.pid)) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(workers) == 2
    time.sleep(3)  # the workers are generating
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(timeout=60) == 143  # it stops its workers, which remove their unfinished files
    deadline = time.monotonic() + 10
    while _running(workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = _running(workers)
    for w in alive:
        os.kill(w, signal.SIGKILL)
    assert not alive, "workers outlived their batch"
    assert not list((tmp_path / "out").rglob(".*.tmp*"))


def test_an_output_folder_with_a_backslash_is_refused(example_scene, tmp_path):
    with pytest.raises(OutputError, match="backslash") as err:
        delivered(example_scene, tmp_path / "a\\b")
    assert err.value.refused and not (tmp_path / "a\\b").exists()


def test_a_usdz_reads_its_own_packaged_request_files(tmp_path):
    from pxr import UsdUtils
    shutil = __import__("shutil")
    shutil.copy(EXAMPLES / "requests" / "photo.png", tmp_path / "sketch.png")
    (tmp_path / "shot.usda").write_text('#usda 1.0\ndef Mesh "Box" (\n    prepend apiSchemas = ["MatFuseRequestAPI"]\n)\n'
                                        '{\n    asset matfuse:sketch = @./sketch.png@\n}\n')
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "shot.usda")), str(tmp_path / "shot.usdz"))
    (tmp_path / "sketch.png").unlink()  # only the package's copy remains
    scan = read_requests(open_scene(tmp_path / "shot.usdz"))
    assert not scan.errors and scan.requests[0].sketch
    assert open(scan.requests[0].sketch, "rb").read() == (EXAMPLES / "requests" / "photo.png").read_bytes()


@pytest.mark.parametrize("config, words", [
    ([1, 2], "expected a JSON object of model settings, got a list"),
    ({"vq": [1]}, "'vq' must be a JSON object, got a list"),
    ({"vq": {"norm_groups": 0}}, "describes a model that cannot be built (ZeroDivisionError"),
    ({"resolution": "256"}, "'resolution' must be a whole number, got \"256\""),
    ({"unet": {"channel_mult": [1, "2"]}}, "'unet.channel_mult' must be a list of whole numbers"),
])
def test_a_broken_model_config_is_named(tmp_path, tiny_model, config, words):
    import json
    import shutil

    from matfuse_usd.model.checkpoint import CheckpointError, from_pretrained
    folder = tmp_path / "model"
    shutil.copytree(tiny_model, folder)
    if isinstance(config, dict):
        good = json.loads((tiny_model / "config.json").read_text())
        config = {**good, **{k: ({**good[k], **v} if isinstance(v, dict) else v) for k, v in config.items()}}
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError) as err:
        from_pretrained(folder)
    assert str(folder / "config.json") in str(err.value) and words in str(err.value)


def test_requests_runs_with_stderr_closed(example_scene):
    run = subprocess.run(f"{sys.executable} -m matfuse_usd.cli requests {example_scene} 2>&-", shell=True,
                         capture_output=False, stdout=subprocess.PIPE, text=True, cwd=REPO, timeout=120)
    assert run.returncode == 0 and "6 valid" in run.stdout, run.stdout
