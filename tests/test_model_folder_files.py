"""A model folder's and a request's files that are not regular files (a FIFO, a device) fail their
requests in one line naming the file, without hanging and without being passed over."""

import os
import shutil
import subprocess
import sys

import pytest

from matfuse_usd.usd.reader import read_requests
from matfuse_usd.usd.scene import open_scene

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def test_a_fifo_for_model_weights_fails_its_scene_without_hanging(example_scene, tmp_path, tiny_model):
    model = tmp_path / "fifo-model"
    model.mkdir()
    (model / "config.json").write_bytes((tiny_model / "config.json").read_bytes())
    os.mkfifo(model / "model.safetensors")
    run = cli("batch", example_scene, "--out", tmp_path / "out", "--model", model, "--no-thumbnail", timeout=120)
    assert run.returncode == 1 and "ERR" in run.stdout and "not a regular file" in run.stdout, run.stdout + run.stderr


def test_a_fifo_for_the_empty_prompt_features_is_refused_not_skipped(example_scene, tmp_path, tiny_model):
    """The empty prompt's features are part of a model folder: a FIFO there fails the model's
    requests in one line naming it, rather than being passed over without a word."""
    model = tmp_path / "fifo-prompt"
    shutil.copytree(tiny_model, model)
    (model / "empty_prompt.safetensors").unlink(missing_ok=True)
    os.mkfifo(model / "empty_prompt.safetensors")
    run = cli("generate", example_scene, "--out", tmp_path / "out", "--model", model, "--steps", "1",
              "--resolution", "32", "--no-thumbnail", "--quiet", timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr
    errors = [line for line in run.stderr.splitlines() if line.startswith("ERR ")]
    assert errors and all("empty_prompt.safetensors: not a regular file" in line for line in errors), run.stderr


def test_a_fifo_edit_source_is_one_error_and_the_others_are_read(example_scene):
    texture = example_scene.parent / "materials" / "stone" / "diffuse.png"
    texture.unlink()
    os.mkfifo(texture)
    scan = read_requests(open_scene(example_scene))
    (err,) = scan.errors
    assert err.prim == "/World/Pillar" and err.attribute == "matfuse:edit:source"
    assert "diffuse.png is not a regular file" in str(err) and len(scan.requests) == 5


def test_edit_sources_obey_the_resolution_cap(example_scene):
    scan = read_requests(open_scene(example_scene), max_resolution=128)
    pillar = [e for e in scan.errors if e.prim == "/World/Pillar"]
    assert pillar and pillar[0].attribute == "matfuse:edit:source" and "above the resolution cap of 128" in str(pillar[0])
