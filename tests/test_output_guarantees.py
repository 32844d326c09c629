"""What a full disk, a kill, colliding names and a careless --out can and cannot do to an output."""

import hashlib
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd import textures
from matfuse_usd.errors import OutputError
from matfuse_usd.textures import read_image, read_maps
from matfuse_usd.usd.reader import read_requests
from matfuse_usd.usd.scene import open_scene
from matfuse_usd.usd.output_folder import write_output
from matfuse_usd.usd.writer import GeneratedMaterial

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

BRICKS = EXAMPLES / "materials" / "bricks"


def cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=600)


def tree(folder):
    """{relative path: sha256} of every file but the lock."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".matfuse.lock"}


def composed_files(root_layer):
    """{file: sha256} of the root layer, its materials layer and every texture that layer names."""
    stage = Usd.Stage.Open(str(root_layer))
    files = [root_layer, *[layer.realPath for layer in stage.GetUsedLayers() if layer.realPath
                           and str(root_layer.parent) in layer.realPath]]
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            value = attr.Get()
            if isinstance(value, Sdf.AssetPath) and value.resolvedPath.startswith(str(root_layer.parent)):
                files.append(value.resolvedPath)
    return {str(f): hashlib.sha256(open(f, "rb").read()).hexdigest() for f in files}


def materials_for(stage, maps_for_index):
    scan = read_requests(stage)
    return [GeneratedMaterial(r, maps_for_index(i), {"model": "test"}) for i, r in enumerate(scan.requests)]


def shifted(maps, amount):
    return maps.replace(diffuse=np.clip(maps.diffuse + amount, 0, 1), roughness=np.clip(maps.roughness + amount, 0, 1))


# --- full disk --------------------------------------------------------------------------------
def test_enospc_at_every_write_leaves_the_previous_output(example_scene, tmp_path, monkeypatch):
    stage = open_scene(example_scene)
    bricks = read_maps(BRICKS)
    out = tmp_path / "out"
    write_output(stage, out, materials_for(stage, lambda i: bricks))
    before = tree(out)
    writes = 5 * 4 + 2  # five materials of four maps, the materials layer, the root layer
    for phase in range(1, writes + 1):
        monkeypatch.setenv("MATFUSE_FAULT_AT", f"{phase}:enospc")
        monkeypatch.setitem(textures._FAULTS, "count", 0)
        with pytest.raises(OutputError, match=r"out: no space left \(needed ~[0-9.]+ MB\)"):
            write_output(stage, out, materials_for(stage, lambda i: shifted(bricks, 0.1)))
        assert tree(out) == before, f"phase {phase} changed the output"
    monkeypatch.delenv("MATFUSE_FAULT_AT")
    write_output(stage, out, materials_for(stage, lambda i: shifted(bricks, 0.1)))  # room again: it completes
    assert tree(out) != before and not list(out.rglob("*.tmp*"))


def test_full_tmpfs_refuses_before_generating_and_keeps_the_output(example_scene, tmp_path, tiny_model):
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root, or no mount permission)")
    try:
        args = ["--model", tiny_model, "--steps", "1", "--quiet", "--no-thumbnail"]
        assert cli("generate", example_scene, "--out", disk / "out", *args).returncode == 0
        before = tree(disk / "out")
        free = shutil.disk_usage(disk).free
        (disk / "filler").write_bytes(b"\0" * (free - 100_000))  # 100 KB left
        run = cli("generate", example_scene, "--out", disk / "out", *args, "--seed", "99")
        assert run.returncode == 2 and "no space left (needed ~" in run.stderr, run.stderr
        assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr
        assert tree(disk / "out") == before
        (disk / "filler").unlink()
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


# --- kills ------------------------------------------------------------------------------------
def test_kill_at_any_phase_leaves_the_previous_output_and_the_next_run_cleans_up(example_scene, tmp_path, tiny_model):
    out = tmp_path / "out"
    args = ["--model", tiny_model, "--steps", "1", "--resolution", "64", "--quiet", "--thumbnail-size", "32"]
    assert cli("generate", example_scene, "--out", out, *args).returncode == 0
    before = composed_files(out / "scene.usda")
    complete = tree(out)
    for phase, hit in ((1, "textures/"), (7, "textures/"), (24, "textures/"), (25, "scene.materials.usda"),
                       (26, "out/scene.usda")):  # a texture, a later one, the last one (six materials), the layers
        killed = cli("generate", example_scene, "--out", out, *args, "--seed", "5",
                     env={**os.environ, "MATFUSE_FAULT_AT": f"{phase}:kill"})
        assert killed.returncode == -signal.SIGKILL, killed.stderr[-500:]  # the kill happened
        assert f"MATFUSE_FAULT_AT {phase}:kill: " in killed.stderr and hit in killed.stderr.splitlines()[-1]
        assert composed_files(out / "scene.usda") == before, f"a kill at write {phase} changed the output"
    assert cli("generate", example_scene, "--out", out, *args).returncode == 0  # the same run as the first
    assert tree(out) == complete  # the killed runs' files and temporaries are gone


def test_sigterm_at_any_phase_removes_this_runs_files_at_once(example_scene, tmp_path, tiny_model):
    """A scheduler cancelling a task (SIGTERM) gets one line and 143, and the run's own files and
    temporaries are gone at once, not only at the next run; the previous output stays whole."""
    out = tmp_path / "out"
    args = ["--model", tiny_model, "--steps", "1", "--resolution", "64", "--quiet", "--thumbnail-size", "32"]
    assert cli("generate", example_scene, "--out", out, *args).returncode == 0
    before, complete = composed_files(out / "scene.usda"), tree(out)
    for phase in (1, 7, 24, 25, 26):  # a texture, a later one, the last one, the materials layer, the root layer
        stopped = cli("generate", example_scene, "--out", out, *args, "--seed", "5",
                      env={**os.environ, "MATFUSE_FAULT_AT": f"{phase}:term"})
        assert stopped.returncode == 143, stopped.stderr[-500:]
        assert stopped.stderr.splitlines()[-1] == "matfuse-usd: terminated", stopped.stderr[-500:]
        assert composed_files(out / "scene.usda") == before, f"a SIGTERM at write {phase} changed the output"
        assert tree(out) == complete, f"a SIGTERM at write {phase} left files behind"


# --- names ------------------------------------------------------------------------------------
def test_colliding_and_deep_names_get_distinct_short_texture_files(tmp_path):
    scene = tmp_path / "names.usda"
    stage = Usd.Stage.CreateNew(str(scene))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    for path in ("/World/M2_B", "/World/B", "/World/b"):
        UsdGeom.Mesh.Define(stage, path).GetPrim().CreateAttribute("matfuse:prompt", Sdf.ValueTypeNames.String).Set("x")
    UsdShade.Material.Define(stage, "/M2/B").GetPrim().CreateAttribute(
        "matfuse:prompt", Sdf.ValueTypeNames.String).Set("y")
    deep = "/World/" + "/".join(f"Level{i:03d}" for i in range(120))
    UsdGeom.Mesh.Define(stage, deep).GetPrim().CreateAttribute("matfuse:prompt", Sdf.ValueTypeNames.String).Set("z")
    stage.GetRootLayer().Save()
    bricks = read_maps(BRICKS)
    stage = open_scene(scene)
    generated = materials_for(stage, lambda i: shifted(bricks, 0.05 * i))
    out = write_output(stage, tmp_path / "out", generated)
    assert len({p.name.lower() for p in out.textures}) == len(generated) * 4
    assert max(len(p.name) for p in out.textures) <= 80
    composed = Usd.Stage.Open(str(out.root_layer))
    for item, i in zip(generated, range(len(generated))):
        material = composed.GetPrimAtPath(out.materials[item.request.prim_path])
        diffuse = material.GetChild("MatFuseDiffuse").GetAttribute("inputs:file").Get().resolvedPath
        np.testing.assert_allclose(read_image(diffuse), np.round(shifted(bricks, 0.05 * i).diffuse * 255) / 255,
                                   atol=1e-6)  # each material reads its own maps


# --- what --out may be ------------------------------------------------------------------------
def test_out_may_not_be_a_system_folder_a_file_or_a_source_layer(example_scene, tmp_path, tiny_model):
    args = ["--model", tiny_model, "--steps", "1", "--quiet", "--no-thumbnail"]
    (tmp_path / "file").write_text("x")
    for out, reason in (("/", "system folder"), ("/usr/share", "system folder"), (tmp_path / "file", "not a folder")):
        run = cli("generate", example_scene, "--out", out, *args)
        assert run.returncode == 2 and reason in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    # A scene that sublayers a hand-written layer where the output's root layer would go.
    lib = example_scene.parent
    (lib / "out").mkdir()
    (lib / "out" / "shot.usda").write_text('#usda 1.0\ndef Xform "Extra" {}\n')
    shot = lib / "shot.usda"
    shot.write_text(example_scene.read_text().replace("#usda 1.0\n(", '#usda 1.0\n(\n    subLayers = [@./out/shot.usda@]', 1))
    before = (lib / "out" / "shot.usda").read_bytes()
    run = cli("generate", shot, "--out", lib / "out", *args)
    assert run.returncode == 2 and "would overwrite a file the source scene uses" in run.stderr, run.stderr
    assert (lib / "out" / "shot.usda").read_bytes() == before and not list((lib / "out").glob("*.png"))


def test_a_hand_written_materials_sublayer_beside_the_source_is_never_touched(example_scene, tmp_path, tiny_model):
    lib = example_scene.parent
    (lib / "shot.materials.usda").write_text('#usda 1.0\ndef Material "HandMade" {}\n')
    text = lib / "shot_text.usda"
    text.write_text(example_scene.read_text().replace("#usda 1.0\n(", '#usda 1.0\n(\n    subLayers = [@./shot.materials.usda@]', 1))
    shot = lib / "shot.usdc"  # as a farm meets it: a binary scene whose output root would be shot.usda
    assert Sdf.Layer.FindOrOpen(str(text)).Export(str(shot))
    before = {p: p.read_bytes() for p in (shot, lib / "shot.materials.usda")}
    for _ in range(2):  # the second run also cleans up after the first
        run = cli("generate", shot, "--out", lib, "--model", tiny_model, "--steps", "1", "--quiet", "--no-thumbnail")
        assert run.returncode == 0, run.stderr
    assert {p: p.read_bytes() for p in before} == before


# --- batch ------------------------------------------------------------------------------------
def test_batch_outputs_are_unique_per_input_and_never_read_back(tmp_path, tiny_model):
    lib = tmp_path / "lib"
    for sub in ("x", "y"):
        (lib / sub).mkdir(parents=True)
        shutil.copytree(EXAMPLES / "requests", lib / sub / "requests")
        shutil.copytree(EXAMPLES / "materials", lib / sub / "materials")
        text = (EXAMPLES / "scene.usda").read_text()
        (lib / sub / "scene.usda").write_text(text.replace("seed = 7", "seed = 8") if sub == "y" else text)
    args = ["--model", tiny_model, "--steps", "1", "--no-thumbnail"]
    run = cli("batch", lib / "x" / "scene.usda", lib / "y" / "scene.usda", "--out", tmp_path / "o", *args)
    assert run.returncode == 0, run.stdout + run.stderr
    roots = sorted(p.relative_to(tmp_path / "o").as_posix() for p in (tmp_path / "o").rglob("scene.usda"))
    assert roots == ["x/scene/scene.usda", "y/scene/scene.usda"]
    for _ in range(2):  # its own output root, inside the input folder, is never an input
        run = cli("batch", lib, "--out", lib / "out", *args)
        assert run.returncode == 0 and "2 scenes" in run.stdout, run.stdout + run.stderr
    assert not (lib / "out" / "out").exists()
    elsewhere = tmp_path / "copied"
    shutil.copytree(lib / "out", elsewhere)  # our outputs, wherever they are, are not scenes to process
    run = cli("batch", elsewhere, "--out", tmp_path / "o2", *args)
    assert "0 scenes" in run.stdout, run.stdout


def test_batch_report_and_out_are_checked_before_any_scene(tmp_path, tiny_model):
    (tmp_path / "file").write_text("x")
    run = cli("batch", EXAMPLES / "scene.usda", "--out", tmp_path / "o", "--report", tmp_path / "file" / "r.json",
              "--model", tiny_model)
    assert run.returncode == 2 and "not a folder" in run.stderr and not (tmp_path / "o" / "scene").exists()


# --- many requests --------------------------------------------------------------------------------
def test_textures_are_written_as_materials_are_added_and_their_maps_dropped(example_scene, tmp_path):
    """A scene of thousands of requests holds one batch of maps: each added material's textures are
    on disk at once (in the writer's staging folder) and its maps are not kept; a writer left
    without finishing leaves nothing."""
    from matfuse_usd.usd.output_folder import OutputWriter
    stage = open_scene(example_scene)
    bricks = read_maps(BRICKS)
    out = tmp_path / "out"
    with OutputWriter(stage, out) as writer:
        for material in materials_for(stage, lambda i: shifted(bricks, 0.02 * i)):
            writer.add(material)
            kept, staged = writer.added[-1]
            assert kept.maps is None and all(f.is_file() and f.parent == writer.textures.staging for f in staged.values())
        paths = writer.finish()
    assert not writer.textures.staging.exists() and len(paths.textures) == 4 * len(writer.added)
    assert all(t.parent == out / "textures" and t.is_file() for t in paths.textures)
    with OutputWriter(stage, tmp_path / "abandoned") as writer:
        writer.add(materials_for(stage, lambda i: bricks)[0])
    assert not writer.textures.staging.exists() and not [p for p in (tmp_path / "abandoned").rglob("*") if p.is_file()]
