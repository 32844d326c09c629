"""The hooks API and the Pyblish plug-ins, with real Pyblish."""

import hashlib
import subprocess
import sys

import pyblish.api
import pytest
import pyblish.util
from pxr import Sdf, Usd, UsdMedia, UsdShade

from matfuse_usd.hooks import JobOptions, problems, process, validate

from .conftest import EXAMPLES, REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

PLUGINS = REPO / "pipeline_hooks" / "pyblish"


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_process_writes_only_into_the_given_layer(example_scene, tmp_path, tiny_model):
    """A host's stage with a session layer and an active layer: only the active layer changes."""
    source_files = {p: digest(p) for p in example_scene.parent.rglob("*") if p.is_file()}
    shot = tmp_path / "shot.usda"
    active = tmp_path / "lighting.usda"
    Sdf.Layer.CreateNew(str(active)).Save()
    root = Sdf.Layer.CreateNew(str(shot))
    root.subLayerPaths = [str(active), str(example_scene)]
    root.defaultPrim = "World"
    root.Save()
    stage = Usd.Stage.Open(str(shot))
    layer = Sdf.Layer.FindOrOpen(str(active))
    stage.GetSessionLayer().ImportFromString('#usda 1.0\nover "World"\n{\n    custom int hostNote = 1\n}\n')
    session_before = stage.GetSessionLayer().ExportToString()
    target_before = stage.GetEditTarget().GetLayer()
    root_before = digest(shot)
    result = process(stage, layer, JobOptions(model=str(tiny_model), steps=2, thumbnail_size=64))
    assert not result.errors and len(result.materials) == 6
    assert stage.GetEditTarget().GetLayer() == target_before  # the host's edit target is untouched
    assert stage.GetSessionLayer().ExportToString() == session_before
    layer.Save()
    assert digest(shot) == root_before
    assert {p: digest(p) for p in example_scene.parent.rglob("*") if p.is_file()} == source_files
    composed = Usd.Stage.Open(str(shot))
    material, _ = UsdShade.MaterialBindingAPI(composed.GetPrimAtPath("/World/Floor")).ComputeBoundMaterial()
    assert material.GetPath() == "/World/Looks/Floor"
    assert material.ComputeSurfaceSource()[0].GetInput("diffuseColor").GetConnectedSources()[0]
    thumbs = UsdMedia.AssetPreviewsAPI(composed.GetDefaultPrim()).GetDefaultThumbnails()
    assert thumbs.defaultImage.resolvedPath == str(tmp_path / "lighting_thumbnail.png")  # beside the layer
    # The layer keeps what it already said, and the hook's binding is an `over`.
    assert Sdf.Layer.FindOrOpen(str(active)).GetPrimAtPath("/World/Floor").specifier == Sdf.SpecifierOver


def test_validate_lists_problems(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\n\ndef Mesh "Box"\n{\n    asset matfuse:sketch = @./missing.png@\n}\n')
    (problem,) = validate(Usd.Stage.Open(str(bad)))
    assert "/Box" in problem and "matfuse:sketch" in problem and "missing.png" in problem
    assert validate(Usd.Stage.Open(str(EXAMPLES / "scene.usda"))) == []


def test_pre_publish_script(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\n\ndef Mesh "Box"\n{\n    int matfuse:resolution = 9\n}\n')
    script = REPO / "pipeline_hooks" / "pre_publish.py"
    ok = subprocess.run([sys.executable, str(script), str(EXAMPLES / "scene.usda")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    out = subprocess.run([sys.executable, str(script), str(bad)], capture_output=True, text=True)
    assert out.returncode == 1 and "matfuse:resolution" in out.stderr


def publish(scene, staging, model):
    pyblish.api.deregister_all_paths()
    pyblish.api.register_plugin_path(str(PLUGINS))
    context = pyblish.api.Context()
    context.data["currentFile"] = str(scene)
    context.data["stagingDir"] = str(staging)
    context.data["matfuseOptions"] = {"model": str(model), "steps": 2}
    return pyblish.util.publish(context=context)


def test_pyblish_publish_of_the_example(example_scene, tmp_path, tiny_model):
    context = publish(example_scene, tmp_path / "publish", tiny_model)
    errors = [r["error"] for r in context.data["results"] if r["error"]]
    assert not errors, errors
    assert {i.name for i in context} >= {"/World/Floor", "/World/Pillar"}
    layer_path = tmp_path / "publish" / "scene.materials.usda"
    layer = Sdf.Layer.FindOrOpen(str(layer_path))
    assert layer.GetPrimAtPath("/World/Looks/Floor")
    assert (tmp_path / "publish" / "scene.materials_thumbnail.png").is_file()
    composed = Sdf.Layer.CreateAnonymous(".usda")
    composed.subLayerPaths = [str(layer_path), str(example_scene)]
    composed.defaultPrim = "World"
    stage = Usd.Stage.Open(composed)
    assert UsdMedia.AssetPreviewsAPI(stage.GetDefaultPrim()).GetDefaultThumbnails().defaultImage.resolvedPath


def test_pyblish_fails_on_a_bad_request_with_the_validator_message(example_scene, tmp_path, tiny_model):
    example_scene.write_text(example_scene.read_text().replace("int matfuse:seed = 1",
                                                               "int matfuse:seed = 1\n        int matfuse:resolution = 100"))
    context = publish(example_scene, tmp_path / "publish", tiny_model)
    failed = [r for r in context.data["results"] if r["error"]]
    assert len(failed) == 1 and failed[0]["plugin"].__name__ == "ValidateMatFuseRequests"
    bad = failed[0]["instance"]  # the one instance whose request is bad, named by its prim
    assert str(failed[0]["error"]).startswith(f"{bad.name}: invalid MatFuse request: matfuse:resolution")
    assert [p["attribute"] for p in bad.data["matfuseProblems"]] == ["matfuse:resolution"]
    assert all(not i.data["matfuseProblems"] for i in context if i is not bad)
    assert not (tmp_path / "publish" / "scene.materials.usda").exists()  # nothing extracted after a failed validation


def test_pyblish_deselected_instances_are_neither_validated_nor_made(example_scene, tmp_path, tiny_model):
    """A request an artist unticks (its instance's "publish" off) is skipped: its bad value does not
    stop the publish, and only the selected requests get materials, each recorded on its instance."""
    example_scene.write_text(example_scene.read_text().replace("int matfuse:seed = 1",
                                                               "int matfuse:seed = 1\n        int matfuse:resolution = 100"))
    pyblish.api.deregister_all_paths()
    pyblish.api.register_plugin_path(str(PLUGINS))
    context = pyblish.api.Context()
    context.data.update(currentFile=str(example_scene), stagingDir=str(tmp_path / "publish"),
                        matfuseOptions={"model": str(tiny_model), "steps": 2})
    pyblish.util.collect(context)
    bad = [i for i in context if any(e.prim == i.name for e in problems(context.data["matfuseStage"]))]
    assert len(bad) == 1
    kept = [i for i in context if i is not bad[0]][:2]
    for instance in context:
        instance.data["publish"] = instance in kept
    pyblish.util.validate(context)
    pyblish.util.extract(context)
    pyblish.util.integrate(context)
    assert not [r["error"] for r in context.data["results"] if r["error"]]
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "publish" / "scene.materials.usda"))
    made = {str(p.path) for p in layer.GetPrimAtPath("/World/Looks").nameChildren}
    assert made == {i.data["matfuseMaterial"] for i in kept} and len(made) == 2
    assert all("matfuseMaterial" not in i.data for i in context if i not in kept)


def test_process_delivers_as_the_pipeline_asks(example_scene, tmp_path, tiny_model):
    """Delivery settings as a pipeline passes them (a dict): metallic workflow, DirectX normals and the
    MaterialX document beside the target layer; glTF is refused in one line (no output folder here)."""
    import MaterialX as mx
    import pytest

    from matfuse_usd.delivery.mtlx import validate as validate_mtlx
    active = tmp_path / "look.usda"
    Sdf.Layer.CreateNew(str(active)).Save()
    stage = Usd.Stage.Open(str(example_scene))
    layer = Sdf.Layer.FindOrOpen(str(active))
    delivery = {"workflow": "metallic", "normal_convention": "directx", "mtlx": True}
    result = process(stage, layer, JobOptions(model=str(tiny_model), steps=2, thumbnail=False, delivery=delivery))
    assert not result.errors and result.mtlx == tmp_path / "look.mtlx"
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(result.mtlx))
    validate_mtlx(doc)
    assert all((tmp_path / i.getInputValue("file")).is_file() for i in doc.getNodes() if i.getCategory() == "image")
    floor = layer.GetPrimAtPath("/World/Looks/Floor")
    assert floor.customData["matfuse"]["workflow"] == "metallic"
    assert floor.customData["matfuse"]["normalConvention"] == "directx"
    for refused in ({"gltf": True}, {"usdz": True}):
        with pytest.raises(ValueError, match="glTF and usdz come from"):
            process(stage, layer, JobOptions(delivery=refused))
