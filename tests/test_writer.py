import hashlib
import re
import shutil

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd.maps import MAP_NAMES
from matfuse_usd.textures import read_image, read_maps
from matfuse_usd.usd.import_maps import import_maps
from matfuse_usd.usd.scene import open_scene
from matfuse_usd.usd.validate import added_errors, validation_errors

from .conftest import EXAMPLES, TEAPOT, TEXCOORD, USD_WG, VEHICLES

BRICKS = EXAMPLES / "materials" / "bricks"


def digest_tree(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def bound_material(stage, path):
    material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(path)).ComputeBoundMaterial()
    return material


def check_network(stage, material_path, tileable=True):
    """The writer's UsdPreviewSurface network, prim by prim and input by input."""
    material = UsdShade.Material(stage.GetPrimAtPath(material_path))
    assert material
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    assert surface.GetInput("useSpecularWorkflow").Get() == 1
    reader = UsdShade.Shader(stage.GetPrimAtPath(f"{material_path}/MatFuseTexCoords"))
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    assert reader.GetInput("varname").GetTypeName() == Sdf.ValueTypeNames.String
    assert reader.GetInput("varname").Get() == "st"
    expected = {"diffuse": ("diffuseColor", "rgb", "sRGB"), "normal": ("normal", "rgb", "raw"),
                "roughness": ("roughness", "r", "raw"), "specular": ("specularColor", "rgb", "sRGB")}
    files = {}
    for name, (surface_input, channel, colour_space) in expected.items():
        (source,), _ = surface.GetInput(surface_input).GetConnectedSources()
        assert source.sourceName == channel
        texture = UsdShade.Shader(source.source.GetPrim())
        assert texture.GetIdAttr().Get() == "UsdUVTexture"
        assert texture.GetInput("sourceColorSpace").Get() == colour_space
        assert texture.GetInput("wrapS").Get() == texture.GetInput("wrapT").Get() == ("repeat" if tileable else "clamp")
        (st_source,), _ = texture.GetInput("st").GetConnectedSources()
        assert st_source.source.GetPath() == reader.GetPath() and st_source.sourceName == "result"
        asset = texture.GetInput("file").Get()
        assert asset.path.startswith("./textures/") and asset.resolvedPath
        files[name] = asset.resolvedPath
        if name == "normal":
            assert tuple(texture.GetInput("scale").Get()) == (2, 2, 2, 1)
            assert tuple(texture.GetInput("bias").Get()) == (-1, -1, -1, 0)
        else:
            assert not texture.GetInput("scale")
    provenance = material.GetPrim().GetCustomDataByKey("matfuse")
    assert provenance["version"] and provenance["requestHash"] and provenance["model"]
    return files


def test_import_maps_on_example(example_scene, tmp_path):
    before = example_scene.read_bytes()
    out = import_maps(open_scene(example_scene), BRICKS, "/World/Floor", tmp_path / "out")
    assert example_scene.read_bytes() == before
    assert out.root_layer.name == "scene.usda" and re.fullmatch(r"scene\.materials\.[0-9a-f]{8}\.usda",
                                                                        out.materials_layer.name)

    stage = Usd.Stage.Open(str(out.root_layer))
    source = Usd.Stage.Open(str(example_scene))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and stage.GetDefaultPrim().GetPath() == "/World"
    assert bound_material(stage, "/World/Floor").GetPath() == "/World/Looks/Floor"
    files = check_network(stage, "/World/Looks/Floor")
    maps, written = read_maps(BRICKS), read_maps(files)
    for name in MAP_NAMES:
        np.testing.assert_allclose(getattr(written, name), getattr(maps, name), atol=1e-6)
    assert read_image(files["roughness"]).shape[2] == 1

    # The binding is an `over` with MaterialBindingAPI, authored in the materials layer only.
    layer = Sdf.Layer.FindOrOpen(str(out.materials_layer))
    spec = layer.GetPrimAtPath("/World/Floor")
    assert spec.specifier == Sdf.SpecifierOver
    assert "MaterialBindingAPI" in spec.GetInfo("apiSchemas").GetAddedOrExplicitItems()
    assert layer.GetPrimAtPath("/World").specifier == Sdf.SpecifierOver
    assert list(Sdf.Layer.FindOrOpen(str(out.root_layer)).subLayerPaths) == \
        [f"./{out.materials_layer.name}", str(example_scene.resolve())]
    assert added_errors(source, stage) == []


def test_rerun_is_idempotent(example_scene, tmp_path):
    import_maps(open_scene(example_scene), BRICKS, "/World/Floor", tmp_path / "out")
    first = digest_tree(tmp_path / "out")
    import_maps(open_scene(example_scene), BRICKS, "/World/Floor", tmp_path / "out")
    assert digest_tree(tmp_path / "out") == first
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "out" / "scene.usda"))
    assert len(layer.subLayerPaths) == 2
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))
    assert [p.GetName() for p in stage.GetPrimAtPath("/World/Looks").GetChildren()].count("Floor") == 1


def test_output_folder_can_be_moved(example_scene, tmp_path):
    import_maps(open_scene(example_scene), BRICKS, "/World/Floor", tmp_path / "out")
    moved = tmp_path / "elsewhere" / "published"
    shutil.move(str(tmp_path / "out"), moved)
    stage = Usd.Stage.Open(str(moved / "scene.usda"))
    assert bound_material(stage, "/World/Floor").GetPath() == "/World/Looks/Floor"
    for name, path in check_network(stage, "/World/Looks/Floor").items():
        assert path.startswith(str(moved)), path


def test_fill_existing_material_and_clamp(example_scene, tmp_path):
    out = import_maps(open_scene(example_scene), BRICKS, "/World/Looks/Stone", tmp_path / "out", tileable=False)
    stage = Usd.Stage.Open(str(out.root_layer))
    check_network(stage, "/World/Looks/Stone", tileable=False)
    assert bound_material(stage, "/World/Pillar").GetPath() == "/World/Looks/Stone"
    assert added_errors(Usd.Stage.Open(str(example_scene)), stage) == []


def test_output_may_not_overwrite_source(example_scene):
    with pytest.raises(Exception, match="would overwrite a file the source scene uses"):
        import_maps(open_scene(example_scene), BRICKS, "/World/Floor", example_scene.parent)


@pytest.mark.parametrize("variant", ["Utah", "Fancy"])
def test_teapot_payload_and_variants(tmp_path, variant):
    """Bind into prims that come from the Teapot's payload and its variant's reference."""
    source_bytes = {p: p.read_bytes() for p in TEAPOT.parent.glob("*.usd")}
    scene = tmp_path / "teapot_variant.usda"
    layer = Sdf.Layer.CreateNew(str(scene))
    layer.subLayerPaths = [str(TEAPOT)]
    layer.defaultPrim = "Teapot"
    over = Sdf.CreatePrimInLayer(layer, "/Teapot")
    over.specifier = Sdf.SpecifierOver
    over.variantSelections["modelVariant"] = variant
    layer.Save()

    stage = open_scene(scene)
    target = "/Teapot/Geometry/Body" if stage.GetPrimAtPath("/Teapot/Geometry/Body") else "/Teapot/Geometry"
    out = import_maps(stage, BRICKS, target, tmp_path / "out")
    result = Usd.Stage.Open(str(out.root_layer))
    assert bound_material(result, target).GetPath() == f"/Teapot/Looks/{target.rsplit('/', 1)[1]}"
    check_network(result, bound_material(result, target).GetPath())
    assert added_errors(Usd.Stage.Open(str(scene)), result) == []
    assert {p: p.read_bytes() for p in TEAPOT.parent.glob("*.usd")} == source_bytes


def test_vehicle_kit_subset_inside_references(tmp_path):
    target = "/vehicleVariant/tractorFullAsset/tractor/geo/tractor/_2_redMax"
    out = import_maps(open_scene(VEHICLES), BRICKS, target, tmp_path / "out")
    result = Usd.Stage.Open(str(out.root_layer))
    assert bound_material(result, target).GetPath() == "/vehicleVariant/Looks/_2_redMax"
    # Its siblings keep the kit's own materials.
    sibling = "/vehicleVariant/tractorFullAsset/tractor/geo/tractor/_3_greyMediumMax"
    assert bound_material(result, sibling).GetPath().name == "greyMediumMaterial"
    assert added_errors(Usd.Stage.Open(str(VEHICLES)), result) == []


def test_texture_coordinate_test_asset(tmp_path):
    target = "/Asset/Scenes/Scene/TopLeftObj/TopLeftMesh/submesh"
    out = import_maps(open_scene(TEXCOORD), BRICKS, target, tmp_path / "out")
    result = Usd.Stage.Open(str(out.root_layer))
    assert bound_material(result, target).GetPath() == "/Asset/Looks/submesh"
    check_network(result, "/Asset/Looks/submesh")
    assert added_errors(Usd.Stage.Open(str(TEXCOORD)), result) == []


def test_source_scenes_validate_as_before():
    """Sanity: the validator runs and reports on real assets (the baseline the writer is held to)."""
    for path in (TEAPOT, VEHICLES, TEXCOORD):
        assert isinstance(validation_errors(Usd.Stage.Open(str(path))), list)
    assert USD_WG.is_dir()
