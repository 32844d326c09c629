"""The thumbnail renderer started in its own process (preview/renderer_process.py): the same
picture as one rendered here, the same error for a scene with nothing to draw, and this process's
own render wherever the started one cannot answer."""

import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from matfuse_usd.preview import renderer_process, thumbnail
from matfuse_usd.textures import read_image

from .conftest import EXAMPLES


def rendered_here(monkeypatch) -> list:
    """Calls of this process's own renderer, recorded (and still made)."""
    calls, write = [], thumbnail.write_thumbnail
    monkeypatch.setattr(thumbnail, "write_thumbnail", lambda *a, **k: calls.append(a) or write(*a, **k))
    return calls


def test_the_started_process_draws_what_this_one_would(tmp_path, monkeypatch):
    for name in ("here", "there"):
        (tmp_path / name).mkdir()
        shutil.copy(EXAMPLES / "scene.usda", tmp_path / name / "scene.usda")
    here = thumbnail.thumbnail_for_output(SimpleNamespace(root_layer=tmp_path / "here" / "scene.usda"), 48)
    calls = rendered_here(monkeypatch)
    with renderer_process.renderer_started():
        there = thumbnail.thumbnail_for_output(SimpleNamespace(root_layer=tmp_path / "there" / "scene.usda"), 48)
    assert calls == []  # drawn by the started process
    np.testing.assert_array_equal(read_image(there), read_image(here))
    assert sorted(p.name for p in there.parent.iterdir()) == ["scene.usda", "scene_thumbnail.png"]  # no temporary
    assert Usd.Stage.Open(str(there.parent / "scene.usda")).GetDefaultPrim().GetMetadata("assetInfo")


def test_a_scene_with_nothing_to_draw_is_the_same_error_from_the_started_process(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    stage.GetRootLayer().Save()
    with pytest.raises(thumbnail.ThumbnailError) as here:
        thumbnail.write_thumbnail(tmp_path / "empty.usda", tmp_path / "here.png", 32)
    with renderer_process.renderer_started(), pytest.raises(thumbnail.ThumbnailError) as there:
        assert renderer_process.render_started(tmp_path / "empty.usda", tmp_path / "there.png", 32)
    assert str(there.value) == str(here.value) and "no renderable geometry" in str(there.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.usda"]


def test_a_stopped_process_leaves_the_picture_to_this_one(tmp_path, monkeypatch):
    shutil.copy(EXAMPLES / "scene.usda", tmp_path / "scene.usda")
    calls = rendered_here(monkeypatch)
    with renderer_process.renderer_started():
        renderer_process._started.kill()
        image = thumbnail.thumbnail_for_output(SimpleNamespace(root_layer=tmp_path / "scene.usda"), 32)
    assert len(calls) == 1 and read_image(image).shape == (32, 32, 3)
    assert renderer_process._started is None  # the block's end stops and forgets its process


def test_an_interrupt_while_the_process_renders_stops_it_and_leaves_no_file(tmp_path):
    import signal

    shutil.copy(EXAMPLES / "scene.usda", tmp_path / "scene.usda")
    def interrupt(*_):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        with renderer_process.renderer_started():
            process = renderer_process._started
            signal.setitimer(signal.ITIMER_REAL, 1.0)  # mid-render: a 2048 px frame takes seconds
            with pytest.raises(KeyboardInterrupt):
                renderer_process.render_started(tmp_path / "scene.usda", tmp_path / "scene_thumbnail.png", 2048)
            assert process.poll() is not None  # stopped at once, not left rendering
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.usda"]
