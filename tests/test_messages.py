"""Every failure a user meets is one line naming what is wrong, with the right exit status."""

import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd.preview.geometry import merge_static, stage_meshes
from matfuse_usd.preview.thumbnail import render_stage

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def cli(*args):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=300)


def one_line(run, status, *words):
    lines = run.stderr.strip().splitlines()
    assert run.returncode == status and len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.mark.parametrize("args, words", [
    (["--steps", "0"], ["--steps", "1..1000"]),
    (["--device", "bogus"], ["--device", "'bogus' is not a device"]),
    (["--seed", str(2**70)], ["--seed", "0..4294967295"]),
    (["--max-resolution", "0"], ["--max-resolution"]),
    (["--guidance", "nan"], ["--guidance", "finite"]),
    (["--model", "tiny"], ["--model", "not a model folder"]),
    (["--resolution", "100"], ["--resolution", "100 is not a multiple of 8 (try 96 or 104)"]),
    (["--resolution", "4"], ["--resolution", "4 is below 8"]),
])
def test_bad_generate_values_are_usage_errors(tmp_path, args, words):
    one_line(cli("generate", EXAMPLES / "scene.usda", "--out", tmp_path / "o", *args), 2, *words)
    assert not (tmp_path / "o").exists()


def test_bf16_on_a_cpu_without_it_is_refused(tmp_path):
    from matfuse_usd.model.devices import cpu_has_bf16
    if cpu_has_bf16() is not False:
        pytest.skip("this CPU has bf16 instructions (or cannot tell)")
    one_line(cli("generate", EXAMPLES / "scene.usda", "--out", tmp_path / "o", "--dtype", "bf16", "--device", "cpu"),
             2, "--dtype bf16", "no bf16 instructions")


def test_what_the_arguments_alone_refuse_is_refused_before_any_heavy_import(tmp_path):
    """A missing scene and a system --out are usage errors (exit 2), answered before torch, a model
    or a stage loads."""
    probe = ("import sys; from matfuse_usd.cli import main; code = main(sys.argv[1:]); "
             "heavy = sorted(m for m in ('torch', 'pxr.Usd', 'pxr.UsdShade') if m in sys.modules); print(code, heavy)")
    for args, words in ((["generate", tmp_path / "nothere.usda", "--out", tmp_path / "o"], ["nothere.usda: no such file"]),
                        (["requests", tmp_path / "nothere.usda"], ["no such file"]),
                        (["generate", EXAMPLES / "scene.usda", "--out", "/usr"], ["--out /usr", "system folder"])):
        run = subprocess.run([sys.executable, "-c", probe, *map(str, args)], capture_output=True, text=True,
                             cwd=REPO, timeout=300)
        one_line(run, 0, *words)  # the probe itself exits 0 and prints main's status
        assert run.stdout.split()[0] == "2" and run.stdout.strip().endswith("[]"), run.stdout
    assert not (tmp_path / "o").exists()


def test_export_and_import_maps_refuse_bad_targets_as_usage_errors(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    for to in ("/", "/proc", "/dev/null", tmp_path / "file"):
        one_line(cli("export", EXAMPLES / "materials" / "bricks", "--to", to), 2, f"--to {to}")
    one_line(cli("import-maps", tmp_path / "nope", "--scene", EXAMPLES / "scene.usda", "--prim", "/World/Floor",
                 "--out", tmp_path / "o"), 2, "nope: not a folder of material maps")
    assert (tmp_path / "file").read_text() == "not a folder"


def test_generate_runs_with_stderr_closed(tmp_path, tiny_model):
    run = subprocess.run(f"{sys.executable} -m matfuse_usd.cli generate {EXAMPLES / 'scene.usda'} --out "
                         f"{tmp_path / 'o'} --model {tiny_model} --steps 1 --resolution 32 --no-thumbnail 2>&-",
                         shell=True, stdout=subprocess.PIPE, text=True, cwd=REPO, timeout=300)
    assert run.returncode == 0 and "wrote" in run.stdout, run.stdout


def test_version_and_the_shard_help_say_what_they_mean():
    from matfuse_usd.version import __version__
    run = cli("--version")
    assert run.returncode == 0 and run.stdout.strip() == f"matfuse-usd {__version__}", run.stdout + run.stderr
    assert "counting from 0" in cli("batch", "--help").stdout


def test_other_usage_errors(tmp_path):
    one_line(cli("batch", EXAMPLES / "scene.usda", "--out", tmp_path / "o", "--jobs", "0"), 2, "--jobs")
    one_line(cli("batch", EXAMPLES / "scene.usda", "--out", tmp_path / "o", "--jobs", "-3"), 2, "--jobs")
    lab = subprocess.run([sys.executable, "-m", "matfuse_lab", "train", "vq", "--out", str(tmp_path / "t"),
                          "--train-seeds", "abc"], capture_output=True, text=True, cwd=REPO)
    one_line(lab, 2, "--train-seeds", "START:STOP")


def test_checkpoint_and_config_errors_name_the_file(tmp_path):
    (tmp_path / "zero.ckpt").write_bytes(b"")
    (tmp_path / "text.ckpt").write_text("hello\n")
    (tmp_path / "bad.json").write_text("{bad")
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "weights.safetensors").write_bytes(b"junk")
    one_line(cli("convert-checkpoint", tmp_path / "zero.ckpt", "--out", tmp_path / "o"), 1, "zero.ckpt", "empty file")
    one_line(cli("convert-checkpoint", tmp_path / "text.ckpt", "--out", tmp_path / "o"), 1, "text.ckpt",
             "not a readable checkpoint")
    one_line(cli("convert-checkpoint", tmp_path / "text.ckpt", "--config", tmp_path / "bad.json", "--out",
                 tmp_path / "o"), 1, "bad.json", "cannot read the config")
    one_line(cli("convert-checkpoint", tmp_path / "m" / "weights.safetensors", "--out", tmp_path / "o"), 1,
             "weights.safetensors", "not a readable safetensors file")


def test_scene_errors_keep_their_location_and_composition_warnings_are_one_line_per_file(tmp_path):
    (tmp_path / "syntax.usda").write_text('#usda 1.0\ndef Xform "World"\n{\n    float x = \n}\n')
    one_line(cli("requests", tmp_path / "syntax.usda"), 1, f"{tmp_path / 'syntax.usda'}:4:5:")
    one_line(cli("preview", tmp_path / "syntax.usda", "--out", tmp_path / "p.png"), 1, "syntax.usda:4:5:")
    (tmp_path / "quote.usda").write_text('#usda 1.0\ndef Xform "World"\n{\n    string s = "abc\n}\n')
    line = one_line(cli("requests", tmp_path / "quote.usda"), 1, "quote.usda:4:", "a string is never closed")
    assert "pegtl" not in line and len(line) < 200, line  # not the parser's C++ grammar names
    (tmp_path / "broken.usda").write_text('#usda 1.0\n(\n    subLayers = [@./missing.usda@, @./cycle.usda@]\n)\n'
                                          'def Xform "World" ( references = @./nope.usda@ ) {}\n')
    (tmp_path / "cycle.usda").write_text('#usda 1.0\n(\n    subLayers = [@./broken.usda@]\n)\n')
    run = cli("requests", tmp_path / "broken.usda")
    warnings = [l for l in run.stderr.splitlines() if l.startswith("WARN ")]
    assert run.returncode == 0 and len(warnings) == len(run.stderr.strip().splitlines()) == 2, run.stderr
    assert any("missing.usda" in w and "nope.usda" in w for w in warnings)  # one line for broken.usda


def test_a_scene_without_meshes_is_written_and_its_thumbnail_skipped(tmp_path, tiny_model):
    scene = tmp_path / "cubes.usda"
    # An Xform with nothing under it (a Cube gprim would be drawn: thumbnails tessellate gprims).
    scene.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World" {\n'
                     '    def Xform "Box" {\n        string matfuse:prompt = "granite"\n    }\n}\n')
    run = cli("generate", scene, "--out", tmp_path / "o", "--model", tiny_model, "--steps", "1", "--quiet",
              "--thumbnail-size", "32")
    assert run.returncode == 0 and "WARN thumbnail skipped" in run.stderr, run.stderr
    assert (tmp_path / "o" / "cubes.usda").is_file()


# --- thumbnails of big scenes ------------------------------------------------------------------
def cube_grid(path, count):
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    material = UsdShade.Material.Define(stage, "/World/Looks/Red")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Red/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.8, 0.1, 0.1))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    for i in range(count):
        cube = UsdGeom.Mesh.Define(stage, f"/World/C{i}")
        size = 0.2 + 0.6 * (i == 0)  # one big cube among small ones
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float32) * size
        cube.CreatePointsAttr(corners + np.array([i % 20, 0, i // 20], np.float32))
        cube.CreateFaceVertexCountsAttr([4] * 6)
        cube.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3])
        UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return Usd.Stage.Open(str(path))


def test_meshes_sharing_a_material_are_drawn_as_one_and_the_triangle_cap_keeps_the_largest(tmp_path):
    stage = cube_grid(tmp_path / "grid.usda", 200)
    meshes, _ = stage_meshes(stage)
    merged, warnings = merge_static(meshes)
    assert len(meshes) == 200 and len(merged) == 1 and len(merged[0].triangles) == 200 * 12 and not warnings
    lo, hi = merged[0].positions.min(0), merged[0].positions.max(0)
    np.testing.assert_allclose(lo, [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hi, [19.2, 0.8, 9.2], atol=1e-5)  # world space: every cube in its place
    capped, warnings = merge_static(meshes, max_triangles=12 * 50)
    assert len(capped[0].triangles) == 12 * 50 and "150 smallest of 200 meshes are not drawn" in warnings[0]
    assert capped[0].path.startswith("/World/C0")  # the big cube is kept
    frame = render_stage(stage, 64)
    red = (frame.image[..., 0] > frame.image[..., 1] + 0.1).mean()
    assert red > 0.01  # the cubes are drawn


def test_ctrl_c_while_the_command_line_loads_is_a_clean_exit():
    """A command loads USD and torch as it starts: an interrupt then is one line, 130. The package
    installs no handler at import (the CLI's `main` does), so a host keeps its own Ctrl-C."""
    code = ("import os, signal, sys, time; from matfuse_usd import cli; "
            "cli._cmd_requests = lambda args: (os.kill(os.getpid(), signal.SIGINT), time.sleep(30)); "
            f"sys.exit(cli.main(['requests', {str(EXAMPLES / 'scene.usda')!r}]))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 130 and run.stderr == "matfuse-usd: interrupted\n", run.stderr
    host = ("import os, signal, sys, time; sys.argv = ['matfuse-usd', 'requests']; import matfuse_usd; "
            "os.kill(os.getpid(), signal.SIGINT); time.sleep(30)")
    as_library = subprocess.run([sys.executable, "-c", host], capture_output=True, text=True, timeout=60)
    assert "KeyboardInterrupt" in as_library.stderr  # imported by a host, the package leaves Ctrl-C to it


def test_names_too_long_for_the_filesystem_are_refused_in_one_line(tmp_path):
    long_folder = tmp_path / ("x" * 300)
    one_line(cli("generate", EXAMPLES / "scene.usda", "--out", long_folder, "--quiet"), 2, "cannot write there")
    one_line(cli("thumbnail", EXAMPLES / "scene.usda", "--out", tmp_path / ("y" * 250 + ".png")), 2,
             "the file name is too long")


def test_a_read_only_picture_folder_is_refused_before_rendering(tmp_path):
    disk = tmp_path / "ro"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root, or no mount permission)")
    try:
        for command in ("thumbnail", "preview"):
            one_line(cli(command, EXAMPLES / "scene.usda", "--out", disk / "picture.png"), 2,
                     "cannot write there", "Read-only file system")
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_device_this_machine_lacks_is_a_usage_error(tmp_path, tiny_model):
    import torch
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    for command, target in (("generate", EXAMPLES / "scene.usda"), ("batch", EXAMPLES / "scene.usda")):
        run = cli(command, target, "--out", tmp_path / command, "--model", tiny_model, "--device", "cuda")
        one_line(run, 2, "--device cuda:")
        assert "matfuse:model" not in run.stderr and not (tmp_path / command / "scene.usda").exists()


def test_a_cut_short_image_is_one_line_naming_the_attribute(example_scene, tmp_path, tiny_model):
    sketch = example_scene.parent / "requests" / "sketch.png"
    sketch.write_bytes(sketch.read_bytes()[: sketch.stat().st_size // 3])
    run = cli("generate", example_scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "1",
              "--resolution", "32", "--no-thumbnail", "--quiet")
    (line,) = [line for line in run.stderr.splitlines() if "sketch" in line]
    assert run.returncode == 1 and "matfuse:sketch" in line and "cut short" in line, run.stderr
    assert "\\n" not in line and "PNG library error" not in line and "libpng" not in run.stderr
    listed = cli("requests", example_scene)  # the header alone tells: `requests` refuses it too
    (line,) = [line for line in listed.stderr.splitlines() if "sketch" in line]
    assert listed.returncode == 1 and line.startswith("ERR ") and "cut short" in line and "libpng" not in listed.stderr


def test_a_damaged_or_cut_short_picture_is_refused_not_read_in_grey(tmp_path):
    """A PNG whose data no longer matches its CRC and a JPEG cut short (libjpeg fills the rest in
    grey and only warns) are errors naming the file; the decoders print nothing of their own."""
    from matfuse_usd.imaging_libraries import cv2
    from matfuse_usd.textures import TextureError, read_image
    code = ("import sys; from matfuse_usd.textures import read_image, TextureError\n"
            "for path in sys.argv[1:]:\n"
            "    try: read_image(path); print('read', path)\n"
            "    except TextureError as err: print('refused', err)\n")
    pixels = (np.random.default_rng(0).random((64, 64, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "whole.png"), pixels)
    cv2.imwrite(str(tmp_path / "whole.jpg"), pixels)
    png = bytearray((tmp_path / "whole.png").read_bytes())
    png[png.index(b"IDAT") + 20] ^= 0xFF  # a byte of the image data
    (tmp_path / "damaged.png").write_bytes(png)
    jpeg = (tmp_path / "whole.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(jpeg[: len(jpeg) // 2])
    files = [tmp_path / n for n in ("whole.png", "whole.jpg", "damaged.png", "cut.jpg")]
    run = subprocess.run([sys.executable, "-c", code, *map(str, files)], capture_output=True, text=True, timeout=60)
    lines = run.stdout.splitlines()
    assert lines[:2] == [f"read {files[0]}", f"read {files[1]}"], run.stdout + run.stderr
    assert lines[2].startswith(f"refused {files[2]}: ") and "CRC" in lines[2]
    assert lines[3].startswith(f"refused {files[3]}: ") and "cut short" in lines[3]
    assert run.stderr == "", run.stderr
    with pytest.raises(TextureError, match="cut short"):
        read_image(files[3])


def test_a_misspelled_attribute_is_warned_once_per_command(example_scene, tmp_path, tiny_model):
    """One WARN line per misspelled attribute, whatever reads the scene again on the way (the job's
    plan, the thumbnail's render of the output)."""
    stage = Usd.Stage.Open(str(example_scene))
    stage.GetPrimAtPath("/World/Floor").CreateAttribute("matfuse:promt", Sdf.ValueTypeNames.String).Set("x")
    stage.GetRootLayer().Save()
    run = cli("generate", example_scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "1",
              "--resolution", "32", "--thumbnail-size", "32", "--quiet")
    warned = [line for line in run.stderr.splitlines() if "matfuse:promt" in line]
    assert run.returncode == 0 and len(warned) == 1 and warned[0].startswith("WARN "), run.stderr
    assert "did you mean matfuse:prompt?" in warned[0]
