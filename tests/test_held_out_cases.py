"""Held-out hostile inputs (a second list of the kinds of case in test_nothing_outside_out.py):
each gives one clear line, reads nothing for ever and renders nothing it must refuse."""

import os
import subprocess
import sys

import pytest

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def test_a_map_linked_to_dev_zero_is_refused_not_read_for_ever(tmp_path, example_scene):
    maps = tmp_path / "maps"
    maps.mkdir()
    for name in ("diffuse", "roughness", "specular"):
        (maps / f"{name}.png").write_bytes((EXAMPLES / "materials" / "bricks" / f"{name}.png").read_bytes())
    (maps / "normal.png").symlink_to("/dev/zero")
    run = cli("import-maps", maps, "--scene", example_scene, "--prim", "/World/Floor", "--out", tmp_path / "out",
              "--no-generate", timeout=120)
    assert run.returncode == 1 and "normal.png: not a regular file" in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_scene_that_is_a_fifo_or_a_folder_is_named_as_such(tmp_path):
    fifo, folder = tmp_path / "fifo.usda", tmp_path / "folder.usda"
    os.mkfifo(fifo)
    folder.mkdir()
    for scene, words in ((fifo, "not a regular file"), (folder, "is a folder")):
        run = cli("requests", scene, timeout=60)
        assert run.returncode == 1 and words in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr


def test_a_picture_named_like_a_layer_is_refused_before_rendering(tmp_path, example_scene):
    target = tmp_path / "scene.usda"
    run = cli("thumbnail", example_scene, "--out", target, timeout=60)
    assert run.returncode == 2 and "a picture's name ends in .png" in run.stderr and not target.exists(), run.stderr
