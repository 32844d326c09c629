"""`matfuse-usd generate` end to end, on a tiny (randomly initialised) model folder."""

import re
import subprocess
import sys

import pytest
from pxr import Usd, UsdMedia, UsdShade

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def generate(*args):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", "generate", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO)


def test_generate_example_scene(example_scene, tmp_path, tiny_model):
    before = example_scene.read_bytes()
    out = generate(example_scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "3", "--quiet",
                   "--thumbnail-size", "64")
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [l for l in out.stdout.splitlines() if " -> " in l]
    assert len(lines) == 6 and all(l.endswith(" s)") or l.endswith(", a batch of 4)") or l.endswith(", a batch of 2)")
                                   for l in lines)  # one line per request: prim, material, its call's time
    assert "[1/6]" not in out.stderr  # --quiet: no progress
    assert example_scene.read_bytes() == before
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    for prim in ("/World/Floor", "/World/Crate", "/World/Panel", "/World/Plinth", "/World/Wall", "/World/Pillar"):
        material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(prim)).ComputeBoundMaterial()
        data = material.GetPrim().GetCustomDataByKey("matfuse")
        assert material.GetPath().GetParentPath() == "/World/Looks" and data["steps"] == 3  # the flag won
        assert data["seed"] == {"/World/Floor": 7, "/World/Crate": 1, "/World/Panel": 2, "/World/Plinth": 3,
                                "/World/Wall": 5, "/World/Pillar": 4}[prim]  # the attribute won over the default
        assert len(data["requestHash"]) == 64 and data["guidanceScale"] == 5.0
    assert len(list((tmp_path / "out" / "textures").glob("*.png"))) == 24
    thumbs = UsdMedia.AssetPreviewsAPI(stage.GetDefaultPrim()).GetDefaultThumbnails()
    assert thumbs.defaultImage.resolvedPath.endswith("scene_thumbnail.png")


def test_a_bad_request_does_not_stop_the_others(example_scene, tmp_path, tiny_model):
    text = example_scene.read_text().replace("int matfuse:seed = 1", "int matfuse:seed = 1\n        int matfuse:resolution = 100")
    example_scene.write_text(text)
    out = generate(example_scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "2",
                   "--no-thumbnail")
    assert out.returncode == 1
    assert "/World/Crate" in out.stderr and "matfuse:resolution" in out.stderr
    assert len([l for l in out.stdout.splitlines() if " -> " in l]) == 5
    # progress on stderr (a pipe here, not a terminal): one line per request made, as it is made
    progress = re.findall(r"^\[(\d)/5\] (/World/\w+) \((\d+\.\d) s(?:, a batch of (\d))?\)$", out.stderr, re.M)
    assert [int(done) for done, *_ in progress] == [1, 2, 3, 4, 5], out.stderr
    assert {prim for _, prim, *_ in progress} == {"/World/Floor", "/World/Panel", "/World/Plinth", "/World/Wall",
                                                  "/World/Pillar"}
    first = 0
    while first < len(progress):  # a batch of n: n lines in a row, with the one call's time
        size = int(progress[first][3] or 1)
        batch = progress[first:first + size]
        assert len(batch) == size and {(s, n) for *_, s, n in batch} == {batch[0][2:]}, out.stderr
        first += size
    assert not (tmp_path / "out" / "scene_thumbnail.png").exists()


def test_missing_model_is_a_clear_error(example_scene, tmp_path):
    out = generate(example_scene, "--out", tmp_path / "out", "--model", tmp_path / "nope", "--no-thumbnail")
    assert out.returncode == 2 and "not a model folder" in out.stderr and "Traceback" not in out.stderr  # before any work


def test_two_scenes_in_one_output_folder_keep_their_own_thumbnails(example_scene, tmp_path, tiny_model):
    other = example_scene.with_name("other.usda")
    other.write_text(example_scene.read_text().replace("seed = 7", "seed = 8"))
    out = tmp_path / "out"
    for scene in (example_scene, other):
        run = generate(scene, "--out", out, "--model", tiny_model, "--steps", "2", "--quiet", "--thumbnail-size", "32")
        assert run.returncode == 0, run.stderr[-2000:]
    for stem in ("scene", "other"):
        stage = Usd.Stage.Open(str(out / f"{stem}.usda"))
        thumbs = UsdMedia.AssetPreviewsAPI(stage.GetDefaultPrim()).GetDefaultThumbnails()
        assert thumbs.defaultImage.resolvedPath == str(out / f"{stem}_thumbnail.png")
    assert (out / "scene_thumbnail.png").read_bytes() != (out / "other_thumbnail.png").read_bytes()


def test_a_photo_request_delivers_the_photo_as_its_diffuse_texture(example_scene, tmp_path, tiny_model):
    import numpy as np

    from matfuse_usd.textures import read_image
    text = example_scene.read_text().replace("asset matfuse:photo = @./requests/photo.png@",
                                             "asset matfuse:photo = @./requests/photo.png@\n        bool matfuse:tileable = 0")
    example_scene.write_text(text)
    out = generate(example_scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "2", "--quiet",
                   "--no-thumbnail")
    assert out.returncode == 0, out.stderr[-2000:]
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/World/Wall")).ComputeBoundMaterial()
    assert material.GetPrim().GetCustomDataByKey("matfuse")["photo"] == "photo.png"  # provenance
    shader = material.ComputeSurfaceSource()[0]
    files = {}
    for name, inp in (("diffuse", "diffuseColor"), ("normal", "normal")):
        source = shader.GetInput(inp).GetConnectedSources()[0][0].source
        files[name] = UsdShade.Shader(source.GetPrim()).GetInput("file").Get().resolvedPath
    photo = read_image(example_scene.parent / "requests" / "photo.png")[..., :3]
    assert np.array_equal(read_image(files["diffuse"]), photo)  # the photo itself, untouched
    assert read_image(files["normal"]).std() > 0  # generated around it
