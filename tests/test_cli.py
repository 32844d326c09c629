import shutil
import subprocess
import sys

import pytest
from pxr import Usd, UsdShade

from .conftest import EXAMPLES

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def test_help_on_every_command():
    for command in ([], ["requests"], ["import-maps"]):
        out = run(*command, "--help")
        assert out.returncode == 0 and "usage: matfuse-usd" in out.stdout


def test_help_builds_its_parser_without_numpy_torch_or_openimageio():
    # `--help` is a user's first command; the package registers its schema but reads nothing else.
    code = ("import runpy, sys\nsys.argv = ['matfuse-usd', 'generate', '--help']\n"
            "try:\n    runpy.run_module('matfuse_usd.cli', run_name='__main__')\nexcept SystemExit as e:\n"
            "    assert not e.code, e.code\n"
            "print(sorted(m for m in ('numpy', 'torch', 'OpenImageIO') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-2000:]
    import matfuse_usd
    assert matfuse_usd.MaterialRequest.__module__ == "matfuse_usd.request" and "MaterialMaps" in dir(matfuse_usd)


def test_usage_error_exits_2():
    assert run("import-maps", "x").returncode == 2
    assert run("no-such-command").returncode == 2


def test_requests_lists_and_exit_codes(example_scene, tmp_path):
    out = run("requests", example_scene)
    assert out.returncode == 0, out.stderr
    assert "/World/Floor" in out.stdout and "6 valid, 0 invalid" in out.stdout
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\n\ndef Mesh "Box"\n{\n    int matfuse:resolution = 13\n}\n\n'
                   'def Mesh "Good"\n{\n    string matfuse:prompt = "granite"\n}\n')
    out = run("requests", bad)
    assert out.returncode == 1
    assert "1 valid, 1 invalid" in out.stdout
    (line,) = out.stderr.strip().splitlines()
    assert str(bad) in line and "/Box" in line and "matfuse:resolution" in line


def test_import_maps_cli(example_scene, tmp_path):
    out = run("import-maps", EXAMPLES / "materials" / "bricks", "--scene", example_scene,
              "--prim", "/World/Crate", "--out", tmp_path / "out")
    assert out.returncode == 0, out.stderr
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Crate")).ComputeBoundMaterial()
    assert material.GetPath() == "/World/Looks/Crate"


def test_errors_are_one_line_without_traceback(example_scene, tmp_path):
    out = run("import-maps", tmp_path, "--scene", example_scene, "--prim", "/World/Crate", "--out", tmp_path / "o")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert "no diffuse map" in line and str(tmp_path) in line
    out = run("import-maps", EXAMPLES / "materials" / "bricks", "--scene", example_scene, "--prim", "/World/Nope",
              "--out", tmp_path / "o")
    assert out.returncode == 1 and "/World/Nope" in out.stderr and "no such prim" in out.stderr
    notusd = tmp_path / "notusd.usda"
    notusd.write_text("this is not usd")
    out = run("requests", notusd)
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1 and "notusd.usda" in out.stderr
    out = run("--debug", "requests", notusd)
    assert "Traceback" in out.stderr


def test_import_maps_generates_the_maps_a_folder_lacks(example_scene, tmp_path, tiny_model):
    import numpy as np

    from matfuse_usd.textures import read_image
    only = tmp_path / "only_diffuse"
    only.mkdir()
    shutil.copy(EXAMPLES / "materials" / "bricks" / "diffuse.png", only / "diffuse.png")
    refused = run("import-maps", only, "--scene", example_scene, "--prim", "/World/Crate", "--out", tmp_path / "o",
                  "--no-generate")
    assert refused.returncode == 1 and "no normal map" in refused.stderr
    out = run("import-maps", only, "--scene", example_scene, "--prim", "/World/Crate", "--out", tmp_path / "out",
              "--model", tiny_model, "--steps", "2")
    assert out.returncode == 0, out.stderr[-2000:]
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Crate")).ComputeBoundMaterial()
    assert material.GetPrim().GetCustomDataByKey("matfuse")["generatedMaps"] == ["normal", "roughness", "specular"]
    textures = {p.name.split("_")[-1].split(".")[0]: p for p in (tmp_path / "out" / "textures").glob("*.png")}
    assert np.array_equal(read_image(textures["diffuse"]), read_image(only / "diffuse.png")[..., :3])  # kept
    assert read_image(textures["normal"]).std() > 0


def test_import_maps_completes_a_folder_of_any_size(example_scene, tmp_path, tiny_model):
    """The missing maps are made at the folder's size (an edit runs at its source's size)."""
    import numpy as np

    from matfuse_usd.textures import read_image, write_image
    only = tmp_path / "small"
    only.mkdir()
    write_image(only / "diffuse.png", np.random.default_rng(0).random((96, 96, 3), np.float32))
    out = run("import-maps", only, "--scene", example_scene, "--prim", "/World/Crate", "--out", tmp_path / "out",
              "--model", tiny_model, "--steps", "1")
    assert out.returncode == 0, out.stderr[-2000:]
    assert {read_image(p).shape[:2] for p in (tmp_path / "out" / "textures").glob("*.png")} == {(96, 96)}


def test_every_command_has_a_description_and_every_flag_a_help_line_without_figures():
    import argparse
    import re

    from matfuse_usd.cli import build_parser

    problems = []

    def walk(parser, name):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for command, sub in action.choices.items():
                    if not sub.description:
                        problems.append(f"{name} {command}: no description")
                    walk(sub, f"{name} {command}")
            elif action.dest != "help" and not action.help:
                problems.append(f"{name} {action.option_strings or action.dest}: no help")
            elif re.search(r"\d(\.\d+)?x\b|\bms\b|\d s\b|~\d", action.help or ""):
                problems.append(f"{name} {action.option_strings}: a measurement in its help: {action.help}")
    walk(build_parser(), "matfuse-usd")
    from matfuse_lab.cli import build_parser as lab_parser
    walk(lab_parser(), "python -m matfuse_lab")
    assert not problems, problems


def test_generate_and_batch_have_a_flag_for_every_job_option():
    """The flags are made from JobOptions' fields: a field added is a flag of both, with its default;
    the delivery and the thumbnail have flags of their own, which reach the same JobOptions."""
    from dataclasses import fields

    from matfuse_usd.delivery import Delivery
    from matfuse_usd.options import JobOptions
    from matfuse_usd.parser import build_parser, job_options
    parser = build_parser()
    for command, thumbnail_size in ((["generate", "s.usda", "--out", "o"], 512), (["batch", "lib", "--out", "o"], 256)):
        assert job_options(parser.parse_args(command)) == JobOptions(thumbnail_size=thumbnail_size)
        given = parser.parse_args([*command, "--steps", "7", "--max-image-pixels", "64", "--sampler", "unipc",
                                   "--mtlx", "--texture-format", "exr", "--usdz", "--no-thumbnail"])
        assert job_options(given) == JobOptions(steps=7, max_image_pixels=64, sampler="unipc", thumbnail=False,
                                                thumbnail_size=thumbnail_size,
                                                delivery=Delivery(mtlx=True, texture_format="exr", usdz=True))
        flags = {a.dest: a for a in parser._subparsers._group_actions[0].choices[command[0]]._actions}
        for f in fields(JobOptions):
            if "help" in f.metadata:
                assert f.name in flags and flags[f.name].help == f.metadata["help"], f.name
            else:
                assert f.name in ("delivery", "thumbnail", "thumbnail_size"), f.name


def test_result_lines_reach_a_file_or_log_as_they_are_made():
    """stdout into a pipe, as into a farm's log: each line arrives as it is printed, not when the
    process ends (Python buffers a pipe unless told otherwise); here the process goes on for a
    minute after its command and the lines must be there meanwhile."""
    import os
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    code = ("import sys, time\nfrom matfuse_usd import cli\n"
            f"cli.main(['requests', {str(EXAMPLES / 'scene.usda')!r}])\ntime.sleep(60)\n")
    run = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True, env=env)
    try:
        first = run.stdout.readline()
        still_running = run.poll() is None
    finally:
        run.kill()
        run.wait()
    assert first.startswith("/World/") and still_running, first


def test_the_console_script_ends_after_the_exit_functions_with_its_status(tmp_path):
    # `run` ends the process without the interpreter's teardown: what a normal exit would still do
    # (exit functions, buffered output to a pipe) must happen, and the command's status must come out.
    ran = tmp_path / "atexit_ran"
    code = ("import atexit, sys\nfrom matfuse_usd import cli\n"
            f"atexit.register(lambda: open({str(ran)!r}, 'w').write('yes'))\n"
            "sys.stdout.reconfigure(line_buffering=False)\n"  # main sets line buffering; the exit must flush anyway
            "sys.argv = ['matfuse-usd', *sys.argv[1:]]\ncli.run()\n")
    out = subprocess.run([sys.executable, "-c", code, "requests", str(EXAMPLES / "scene.usda")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert ran.read_text() == "yes"
    assert out.stdout.count("/World/") >= 6, out.stdout  # every request line reached the pipe
    missing = subprocess.run([sys.executable, "-c", code, "requests", str(tmp_path / "no_such.usda")],
                             capture_output=True, text=True)
    assert missing.returncode == 2 and "no_such.usda" in missing.stderr
