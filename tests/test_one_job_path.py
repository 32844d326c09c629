"""generate, batch and the hooks share one job path: the same options, limits, maps and thumbnail policy."""

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pyblish.api
import pyblish.util
import pytest
from pxr import Sdf, Usd

from matfuse_usd.errors import OutputError
from matfuse_usd.hooks import JobOptions, process
from matfuse_usd.preview.registration import thumbnail_is_current
from matfuse_usd.textures import read_image
from matfuse_usd.usd.reader import read_requests
from matfuse_usd.usd.scene import open_scene

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

PLUGINS = REPO / "pipeline_hooks" / "pyblish"
FAST = ["--steps", "1", "--resolution", "32", "--no-thumbnail"]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=900)


def textures(folder):
    return {p.name: read_image(p) for p in sorted((folder / "textures").iterdir())}


def test_batch_exr_maps_equal_generates_float_maps(example_scene, tmp_path, tiny_model):
    """The batch cache keeps the model's maps exactly: EXR delivered from it (a later run with
    another delivery) holds the float values `generate` writes, not 8-bit steps. (Batch makes each
    entry alone and `generate` batches requests: they differ by float rounding, at most a step of
    the half floats EXR stores, in fp32: bf16 rounds each batch its own way, by up to 0.02 here.)"""
    model = ["--model", tiny_model, *FAST, "--dtype", "fp32"]
    run = cli("generate", example_scene, "--out", tmp_path / "gen", *model, "--texture-format", "exr", "--quiet")
    assert run.returncode == 0, run.stderr
    first = cli("batch", example_scene, "--out", tmp_path / "batch", *model)  # png8: fills the cache
    assert first.returncode == 0 and "6 generated" in first.stdout, first.stdout + first.stderr
    second = cli("batch", example_scene, "--out", tmp_path / "batch", *model, "--texture-format", "exr")
    assert second.returncode == 0 and "0 generated, 6 cached" in second.stdout, second.stdout + second.stderr
    ours, theirs = textures(tmp_path / "batch" / "scene"), textures(tmp_path / "gen")
    strip = re.compile(r"\.[0-9a-f]{8}\.exr$")  # content-named: rounding may change a name's hash
    ours = {strip.sub(".exr", name): pixels for name, pixels in ours.items()}
    theirs = {strip.sub(".exr", name): pixels for name, pixels in theirs.items()}
    assert ours.keys() == theirs.keys() and len(ours) == 24
    for name, pixels in ours.items():
        np.testing.assert_allclose(pixels, theirs[name], rtol=0, atol=2e-3, err_msg=name)
    steps = np.concatenate([p.ravel() for p in ours.values()]) * 255
    assert np.abs(steps - np.round(steps)).max() > 0.01  # float data, not 8-bit values in an EXR


def materials(root_layer):
    stage = Usd.Stage.Open(str(root_layer))
    return {str(p.GetPath()): dict(p.GetCustomDataByKey("matfuse")) for p in stage.Traverse()
            if p.GetTypeName() == "Material" and p.GetCustomDataByKey("matfuse")}


def test_batch_takes_the_seed_dtype_and_resolution_cap(example_scene, tmp_path, tiny_model):
    model = ["--model", tiny_model, *FAST]
    run = cli("batch", example_scene, "--out", tmp_path / "seeded", *model, "--seed", "5")
    assert run.returncode == 0, run.stdout + run.stderr
    recorded = materials(tmp_path / "seeded" / "scene" / "scene.usda")
    assert recorded and all(m["seed"] == 5 and m["backend"] for m in recorded.values())  # the backend, cached too
    capped = cli("batch", example_scene, "--out", tmp_path / "capped", *model, "--max-resolution", "16")
    assert capped.returncode == 1 and "ERR" in capped.stdout and "matfuse:resolution" in capped.stdout, capped.stdout
    assert not (tmp_path / "capped" / "scene").exists()
    from matfuse_usd.model.devices import resolve_dtype
    auto = None if resolve_dtype("auto") == "fp32" else "bf16"  # --dtype auto, the default: as probed here
    assert all(m.get("dtype") == auto for m in recorded.values())
    fp32 = cli("batch", example_scene, "--out", tmp_path / "fp32", *model, "--seed", "5", "--dtype", "fp32")
    assert fp32.returncode == 0, fp32.stdout + fp32.stderr
    exact = materials(tmp_path / "fp32" / "scene" / "scene.usda")
    assert exact.keys() == recorded.keys() and all("dtype" not in m for m in exact.values())
    same_keys = [exact[p]["cacheKey"] == m["cacheKey"] for p, m in recorded.items()]
    assert all(same_keys) if auto is None else not any(same_keys)  # bf16's maps are not fp32's


def layer_for(tmp_path, name="target.usda"):
    return Sdf.Layer.CreateNew(str(tmp_path / name))


def test_hooks_take_the_seed_and_resolution_cap(example_scene, tmp_path, tiny_model):
    stage = open_scene(example_scene)
    fast = dict(model=str(tiny_model), steps=1, resolution=32, thumbnail=False)
    layer = layer_for(tmp_path)
    result = process(stage, layer, JobOptions(**fast, seed=9))
    assert not result.errors and result.materials
    floor = layer.GetPrimAtPath("/World/Looks/Floor")
    assert floor.customData["matfuse"]["seed"] == 9
    capped = process(stage, layer_for(tmp_path, "capped.usda"), JobOptions(**fast, max_resolution=16))
    assert not capped.materials and capped.errors
    assert all(e.attribute in ("matfuse:resolution", "matfuse:edit:source", "matfuse:photo") and "cap of 16" in str(e)
               for e in capped.errors), capped.errors


def mount_tmpfs(folder):
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(folder)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root, or no mount permission)")
    free = shutil.disk_usage(folder).free
    (folder / "filler").write_bytes(b"\0" * (free - 100_000))  # 100 KB left


def test_batch_and_hooks_check_the_space_before_generating(example_scene, tmp_path, tiny_model):
    disk = tmp_path / "disk"
    mount_tmpfs(disk)
    try:
        run = cli("batch", example_scene, "--out", disk / "out", "--model", tiny_model, "--steps", "1",
                  "--resolution", "512", "--no-thumbnail")
        assert run.returncode == 1 and "no space left (needed ~" in run.stdout, run.stdout + run.stderr
        assert not list((disk / "out").rglob("*.exr")) and not (disk / "out" / "scene").exists()
        options = JobOptions(model=str(tiny_model), steps=1, resolution=512, thumbnail=False)
        with pytest.raises(OutputError, match="no space left"):
            process(open_scene(example_scene), Sdf.Layer.CreateAnonymous(".usda"), options,
                    texture_dir=str(disk / "textures"))
        assert not (disk / "textures").exists()
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def meshless_scene(tmp_path):
    scene = tmp_path / "meshless.usda"
    scene.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\n\ndef Xform "World"\n{\n'
                     '    def Xform "Slot" (\n        prepend apiSchemas = ["MatFuseRequestAPI"]\n    )\n    {\n'
                     '        string matfuse:prompt = "oak planks"\n    }\n}\n')
    return scene


def test_one_thumbnail_policy_for_a_scene_with_nothing_to_picture(tmp_path, tiny_model):
    """generate records why there is no picture (as batch does); the hooks warn instead of failing."""
    scene = meshless_scene(tmp_path)
    run = cli("generate", scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "1",
              "--resolution", "32", "--quiet")
    assert run.returncode == 0 and "WARN thumbnail skipped" in run.stderr, run.stderr
    assert thumbnail_is_current(tmp_path / "out" / "meshless.usda")  # a batch rerun takes it as complete
    result = process(open_scene(scene), layer_for(tmp_path),
                     JobOptions(model=str(tiny_model), steps=1, resolution=32, thumbnail_size=32))
    assert not result.errors and result.materials and result.thumbnail is None
    assert any("thumbnail skipped" in w for w in result.warnings), result.warnings


def test_one_options_type_for_the_three_front_doors(example_scene, tmp_path, tiny_model):
    """generate_scene, run_batch and process take the same JobOptions: the same thumbnail and usdz
    policy for both output folders (generate_scene makes its own, as batch does), the same files."""
    from matfuse_usd import Delivery, generate_scene, run_batch
    options = JobOptions(model=str(tiny_model), steps=1, resolution=32, thumbnail_size=32,
                         delivery=Delivery(usdz=True, texture_format="png16"))
    result = generate_scene(example_scene, tmp_path / "gen", options, progress=False)
    assert not result.errors and result.output.thumbnail == tmp_path / "gen" / "scene_thumbnail.png"
    assert thumbnail_is_current(result.output.root_layer)
    assert read_image(result.output.thumbnail).shape[:2] == (32, 32)
    package = tmp_path / "gen" / "scene.usdz"
    assert result.output.extras == [package]
    assert any(name.endswith("scene_thumbnail.png") for name in Sdf.ZipFile.Open(str(package)).GetFileNames())
    [report] = run_batch([str(example_scene)], tmp_path / "batch", options, out=open("/dev/null", "w"))
    assert report.status == "OK", report.reason
    # The same files (the materials layer's name aside: batch's records the cache keys too), the
    # textures byte for byte.
    named = lambda folder: {re.sub(r"materials\.[0-9a-f]{8}\.usda$", "materials.usda", p.relative_to(folder).as_posix())
                            for p in folder.rglob("*") if p.is_file()}  # noqa: E731
    assert named(tmp_path / "batch" / "scene") == named(tmp_path / "gen")
    assert {"scene.usdz", "scene_thumbnail.png", "scene.materials.usda"} <= named(tmp_path / "gen")
    assert textures(tmp_path / "batch" / "scene").keys() == textures(tmp_path / "gen").keys()
    layer = Sdf.Layer.CreateAnonymous(".usda")
    with pytest.raises(ValueError, match="glTF and usdz come from"):  # a layer is not an output folder
        process(open_scene(example_scene), layer, options, texture_dir=tmp_path / "tex")


def test_the_pyblish_collector_finds_the_requests_that_requests_lists(tmp_path):
    """Request prims inside instances (instance proxies) are requests for the collector too."""
    scene = tmp_path / "instanced.usda"
    scene.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\n\nclass Xform "Proto"\n{\n'
                     '    def Cube "Box" (\n        prepend apiSchemas = ["MatFuseRequestAPI"]\n    )\n    {\n'
                     '        string matfuse:prompt = "rusted metal"\n    }\n}\n\n'
                     'def Xform "World"\n{\n    def Xform "A" (\n        instanceable = true\n'
                     '        prepend references = </Proto>\n    )\n    {\n    }\n'
                     '    def Cube "Plain" (\n        prepend apiSchemas = ["MatFuseRequestAPI"]\n    )\n    {\n'
                     '        string matfuse:prompt = "oak"\n    }\n}\n')
    scan = read_requests(open_scene(scene))  # the one inside the instance is listed as an error
    listed = [r.prim_path for r in scan.requests] + [e.prim for e in scan.errors]
    assert sorted(listed) == ["/World/A/Box", "/World/Plain"]
    pyblish.api.deregister_all_paths()
    pyblish.api.register_plugin_path(str(PLUGINS))
    context = pyblish.api.Context()
    context.data["currentFile"] = str(scene)
    collectors = [p for p in pyblish.api.discover() if p.order < pyblish.api.ValidatorOrder]
    pyblish.util.publish(context=context, plugins=collectors)
    assert sorted(i.data["primPath"] for i in context) == sorted(listed)


def test_a_cache_entry_of_the_older_layout_is_generated_again(example_scene, tmp_path, tiny_model):
    """Entries from before the float cache (8-bit PNG maps, no record) are replaced, not read."""
    args = ["--model", tiny_model, *FAST]
    assert cli("batch", example_scene, "--out", tmp_path / "out", *args).returncode == 0
    entries = [e for e in (tmp_path / "out" / ".cache").glob("*/*") if e.is_dir()]
    for entry in entries:
        (entry / "record.json").unlink()
    run = cli("batch", example_scene, "--out", tmp_path / "out", *args, "--texture-format", "exr")
    assert run.returncode == 0 and "6 generated" in run.stdout, run.stdout + run.stderr
    assert all(json.loads((e / "record.json").read_text())["model"] for e in entries)


def test_exr_files_of_the_same_pixels_are_the_same_bytes(tmp_path):
    """No time stamp in an EXR header: content-named textures keep their names from run to run."""
    import time

    from matfuse_usd.textures import write_image
    pixels = np.random.default_rng(0).random((8, 8, 3), dtype=np.float32)
    first = write_image(tmp_path / "a" / "map.exr", pixels, "exr", content_named=True)
    time.sleep(1.1)  # the header's DateTime has whole seconds
    second = write_image(tmp_path / "b" / "map.exr", pixels, "exr", content_named=True)
    assert first.name == second.name and first.read_bytes() == second.read_bytes()


def test_generate_and_batch_take_a_clip_folder(example_scene, tmp_path):
    """A model with the official (CLIP) prompt towers runs from the command line with --clip-dir."""
    import torch

    from matfuse_usd.model.checkpoint import save_pretrained
    from matfuse_usd.model.config import MatFuseConfig, tiny
    from matfuse_usd.model.matfuse import MatFuseModel

    from .test_prompt_towers import save_small_clip
    config = tiny().to_dict()
    config["conditions"]["prompt_encoder"] = "clip"
    torch.manual_seed(0)
    model = save_pretrained(MatFuseModel(MatFuseConfig.from_dict(config)), tmp_path / "clip-model")
    clip = save_small_clip(tmp_path / "clip", projection_dim=config["unet"]["context_dim"])
    missing = cli("generate", example_scene, "--out", tmp_path / "none", "--model", model, *FAST, "--quiet")
    assert missing.returncode == 1 and "MATFUSE_CLIP_DIR" in missing.stderr, missing.stderr
    for command, out in (("generate", "gen"), ("batch", "batch")):
        run = cli(command, example_scene, "--out", tmp_path / out, "--model", model, "--clip-dir", clip, *FAST)
        assert run.returncode == 0, run.stdout + run.stderr


def test_threads_is_the_thread_count_the_model_runs_with(tiny_model):
    """A farm task sharing a node takes its share of the cores (`--threads`, JobOptions.threads)."""
    import torch

    from matfuse_usd.job import run_job
    from matfuse_usd.request import MaterialRequest

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        generated, errors = run_job([MaterialRequest(model=str(tiny_model), steps=1, resolution=32)],
                                    JobOptions(threads=1, backend="eager"))
        assert not errors and len(generated) == 1
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
