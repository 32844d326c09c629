"""Every real asset through every command: the 192 scene files of ../shared/fixtures/usd-wg, and
scenes built for what they lack. Each command exits 0 or gives one clear line, never a traceback.

The commands run in this one process through `cli.main` (the same code path as the console
script, without paying the imports 192 times).
"""

import re
import shutil

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd.cli import main

from .conftest import USD_WG

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

SCENES = sorted(p for p in USD_WG.rglob("*") if p.suffix in (".usd", ".usda", ".usdc", ".usdz"))


def run(capsys, *args):
    """(exit status, stdout) of one command; a failure must be one line on stderr, no traceback."""
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    if status:
        errors = [line for line in lines if not line.startswith("WARN ")]
        assert status in (1, 2) and len(errors) == 1 and "Traceback" not in err, (args, err)
        # An exception the package did not expect is printed with its type: a bug, not a message.
        assert not re.search(r"error: [A-Za-z]+(Error|Exception): ", errors[0]), (args, errors[0])
    return status, (out if not status else errors[0])


def test_the_library_is_there():
    assert len(SCENES) == 192, "../shared/fixtures/usd-wg is incomplete"


def test_requests_and_thumbnail_of_every_scene(capsys, tmp_path):
    failures, pictures = {}, 0
    for i, scene in enumerate(SCENES):
        status, message = run(capsys, "requests", scene)
        if status == 1:  # a scene that cannot be opened says so on its one line; nothing else fails here
            failures[scene.relative_to(USD_WG).as_posix()] = message
        status, message = run(capsys, "thumbnail", scene, "--out", tmp_path / f"{i}.png", "--size", "32")
        if status:  # only a scene USD cannot open, or one with nothing to draw (materials, settings)
            assert "not a USD scene" in message or "no renderable geometry" in message, (scene, message)
        pictures += status == 0
    # The two scenes USD itself refuses to open (an invalid framesPerSecond) and no other.
    assert sorted(failures) == ["test_assets/foundation/stage_configuration/framesPerSecond/framesPerSecond_-1.usda",
                                "test_assets/foundation/stage_configuration/framesPerSecond/framesPerSecond_0.usda"]
    # Every scene with a mesh or a gprim (cubes, spheres, ...) is pictured, but weird_matrix_transform:
    # its one cube's matrix is singular (and projective), so there is nothing to see.
    assert pictures >= 145


def drawable_prim(stage):
    """The first Mesh or gprim a request can be authored on (not inside an instance)."""
    for prim in stage.Traverse():
        if (prim.IsA(UsdGeom.Mesh) or prim.IsA(UsdGeom.Gprim)) and not prim.IsInstanceProxy():
            return prim
    return None


def with_request(scene, folder):
    """A shot layer over `scene` that asks for a material on its first drawable prim, or None."""
    stage = Usd.Stage.Open(str(scene))
    prim = drawable_prim(stage) if stage else None
    if prim is None:
        return None
    layer = Sdf.Layer.CreateNew(str(folder / f"{scene.stem}_shot.usda"))
    layer.subLayerPaths.append(str(scene))
    if stage.GetRootLayer().defaultPrim:
        layer.defaultPrim = stage.GetRootLayer().defaultPrim
    spec = Sdf.CreatePrimInLayer(layer, prim.GetPath())
    spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["MatFuseRequestAPI"]))
    Sdf.AttributeSpec(spec, "matfuse:prompt", Sdf.ValueTypeNames.String).default = "weathered oak planks"
    Sdf.AttributeSpec(spec, "matfuse:resolution", Sdf.ValueTypeNames.Int).default = 64
    layer.Save()
    return folder / f"{scene.stem}_shot.usda"


def one_scene_per_folder():
    folders = {}
    for scene in SCENES:
        folders.setdefault(scene.relative_to(USD_WG).parts[:2], []).append(scene)
    return folders


def test_generate_preview_and_export_on_one_scene_of_each_folder(capsys, tmp_path, tiny_model):
    generated = []
    for parts, scenes in sorted(one_scene_per_folder().items()):
        folder = tmp_path / "_".join(parts)
        folder.mkdir()
        shot = next((s for s in (with_request(scene, folder) for scene in scenes) if s), None)
        if shot is None:
            continue
        out = folder / "out"
        status, stdout = run(capsys, "generate", shot, "--out", out, "--model", tiny_model, "--steps", "1",
                             "--thumbnail-size", "32", "--quiet")
        assert status == 0 and "wrote" in stdout, (shot, stdout)
        root = out / shot.name
        assert run(capsys, "preview", root, "--out", folder / "sheet.png")[0] == 0
        assert run(capsys, "export", root, "--to", folder / "library")[0] == 0
        assert list((folder / "library").glob("*/material.json"))
        generated.append(parts)
    assert len(generated) >= 12, generated  # every folder but those without drawable geometry


# --- what the shared assets lack ------------------------------------------------------------------
def build_scenes(folder):
    """Scenes a studio library holds that usd-wg does not: {name: path}."""
    scenes = {}

    def new(name):
        stage = Usd.Stage.CreateNew(str(folder / name))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
        scenes[name] = folder / name
        return stage

    def cube(stage, path, request=True):
        mesh = UsdGeom.Mesh.Define(stage, path)
        mesh.CreatePointsAttr([(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1),
                               (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)])
        mesh.CreateFaceVertexCountsAttr([4] * 6)
        mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 2, 3, 7, 6, 1, 2, 6, 5, 0, 4, 7, 3])
        if request:
            mesh.GetPrim().CreateAttribute("matfuse:prompt", Sdf.ValueTypeNames.String).Set("green slate tiles")
            mesh.GetPrim().CreateAttribute("matfuse:resolution", Sdf.ValueTypeNames.Int).Set(64)
        return mesh

    # A PointInstancer of two prototypes, chosen per instance by protoIndices, one of them nested.
    stage = new("instancer.usda")
    cube(stage, "/World/Floor")
    instancer = UsdGeom.PointInstancer.Define(stage, "/World/Rocks")
    cube(stage, "/World/Rocks/Protos/Small", request=False)
    inner = UsdGeom.PointInstancer.Define(stage, "/World/Rocks/Protos/Cluster")
    cube(stage, "/World/Rocks/Protos/Cluster/Protos/Pebble", request=False)
    inner.CreatePrototypesRel().SetTargets(["/World/Rocks/Protos/Cluster/Protos/Pebble"])
    inner.CreatePositionsAttr([(0, 0, 0), (0.5, 0, 0)])
    inner.CreateProtoIndicesAttr([0, 0])
    instancer.CreatePrototypesRel().SetTargets(["/World/Rocks/Protos/Small", "/World/Rocks/Protos/Cluster"])
    instancer.CreatePositionsAttr([(3, 0, 0), (-3, 0, 0), (0, 0, 3)])
    instancer.CreateProtoIndicesAttr([1, 0, 1])
    stage.Save()

    # Instanceable references, variants, a payload, GeomSubsets, an animated transform.
    asset = new("asset.usda")
    cube(asset, "/World/Body", request=False)
    variants = asset.GetDefaultPrim().GetVariantSets().AddVariantSet("size")
    for name, scale in (("small", 0.5), ("large", 2.0)):
        variants.AddVariant(name)
        variants.SetVariantSelection(name)
        with variants.GetVariantEditContext():
            UsdGeom.Xformable(asset.GetPrimAtPath("/World/Body")).AddScaleOp().Set((scale,) * 3)
    asset.Save()
    stage = new("composed.usda")
    for i in range(2):
        prim = stage.DefinePrim(f"/World/Crate{i}")
        prim.GetReferences().AddReference(str(scenes["asset.usda"]))
        prim.SetInstanceable(True)
        prim.GetVariantSet("size").SetVariantSelection("large" if i else "small")
        prim.CreateAttribute("matfuse:prompt", Sdf.ValueTypeNames.String).Set("painted wood")
        prim.CreateAttribute("matfuse:resolution", Sdf.ValueTypeNames.Int).Set(64)
    stage.DefinePrim("/World/Payloaded").GetPayloads().AddPayload(str(scenes["asset.usda"]))
    walls = cube(stage, "/World/Walls")
    for name, faces in (("Front", [0, 1, 2]), ("Back", [3, 4, 5])):
        subset = UsdGeom.Subset.Define(stage, f"/World/Walls/{name}")
        subset.CreateIndicesAttr(faces)
        subset.CreateElementTypeAttr("face")
        subset.CreateFamilyNameAttr("materialBind")
    UsdGeom.Xformable(walls).AddTranslateOp().Set((0, 1, 0), 1.0)
    UsdGeom.Xformable(walls).GetOrderedXformOps()[0].Set((0, 3, 0), 24.0)
    stage.Save()

    # A MaterialX shader usd-core cannot read, bound to a requested mesh.
    stage = new("materialx.usda")
    mesh = cube(stage, "/World/Box")
    material = UsdShade.Material.Define(stage, "/World/Looks/Mtlx")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/Mtlx/Surface")
    shader.CreateIdAttr("ND_open_pbr_surface_surfaceshader")
    shader.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).Set((0.8, 0.2, 0.1))
    material.CreateSurfaceOutput("mtlx").ConnectToSource(shader.ConnectableAPI(), "out")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    stage.Save()

    # The same scene as crate (binary) and as a package.
    usdc = folder / "binary.usdc"
    Sdf.Layer.FindOrOpen(str(scenes["materialx.usda"])).Export(str(usdc))
    scenes["binary.usdc"] = usdc
    from pxr import UsdUtils
    usdz = folder / "package.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(scenes["instancer.usda"])), str(usdz))
    scenes["package.usdz"] = usdz
    return scenes


def test_built_scenes_through_every_command(capsys, tmp_path, tiny_model):
    folder = tmp_path / "built"
    folder.mkdir()
    for name, scene in build_scenes(folder).items():
        if name == "asset.usda":
            continue
        assert run(capsys, "requests", scene)[0] == 0, name
        assert run(capsys, "thumbnail", scene, "--out", folder / f"{name}.png", "--size", "48")[0] == 0, name
        out = tmp_path / "out" / name.replace(".", "_")
        status, stdout = run(capsys, "generate", scene, "--out", out, "--model", tiny_model, "--steps", "1",
                             "--thumbnail-size", "32", "--quiet")
        assert status == 0 and "thumbnail" in stdout, (name, stdout)
        root = out / f"{scene.stem}.usda"
        assert run(capsys, "preview", root, "--out", folder / f"{name}_sheet.png")[0] == 0, name
        assert run(capsys, "export", root, "--to", tmp_path / "library" / name)[0] == 0, name


def test_a_moved_output_resolves_every_asset_inside_itself(capsys, tmp_path, tiny_model):
    """The delivered folder is what gets moved: every asset path we author resolves inside it."""
    folder = tmp_path / "built"
    folder.mkdir()
    scene = build_scenes(folder)["composed.usda"]
    out = tmp_path / "out"
    assert run(capsys, "generate", scene, "--out", out, "--model", tiny_model, "--steps", "1",
               "--thumbnail-size", "32", "--quiet")[0] == 0
    moved = tmp_path / "moved"
    shutil.move(out, moved)
    layers = [Sdf.Layer.FindOrOpen(str(p)) for p in moved.glob("*.usda")]
    ours = [layer for layer in layers if "matfuse" in layer.customLayerData]
    assert len(ours) == 2  # the root layer and the materials layer
    stage = Usd.Stage.Open(str(moved / "composed.usda"))
    checked = 0
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            value = attr.Get()
            if isinstance(value, Sdf.AssetPath) and value.path and _authored_in(attr, ours):
                assert value.resolvedPath.startswith(str(moved)), (attr.GetPath(), value)
                checked += 1
    info = dict(stage.GetDefaultPrim().GetAssetInfo())
    thumbnail = info["previews"]["thumbnails"]["default"]["defaultImage"]
    assert (moved / thumbnail.path).is_file()
    assert checked >= 4


def _authored_in(attr, layers) -> bool:
    return any(spec.layer in layers for spec in attr.GetPropertyStack())


def test_broken_meshes_are_left_out_by_name_and_the_rest_is_drawn(capsys, tmp_path):
    from matfuse_usd.preview.geometry import stage_meshes
    stage = Usd.Stage.CreateNew(str(tmp_path / "broken.usda"))
    for name, points, indices in (("Good", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [0, 1, 2]),
                                  ("OutOfRange", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [0, 1, 99]),
                                  ("NotFinite", [(0, 0, 0), (float("nan"), 0, 0), (1, 1, 0)], [0, 1, 2])):
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        mesh.CreatePointsAttr(points)
        mesh.CreateFaceVertexCountsAttr([3])
        mesh.CreateFaceVertexIndicesAttr(indices)
    skewed = UsdGeom.Cube.Define(stage, "/World/Skewed")
    skewed.AddTransformOp().Set(Gf.Matrix4d(2, 0, 0, 4, 0, 2, 0, 8, 0, 0, 2, 12, 13, 14, 15, 1))
    flat = UsdGeom.Sphere.Define(stage, "/World/Flat")
    flat.AddTransformOp().Set(Gf.Matrix4d(1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 0, 0, 0, 1))
    stage.Save()
    meshes, warnings = stage_meshes(stage)
    assert sorted(m.path for m in meshes) == ["/World/Good", "/World/Skewed"]
    assert any("/World/OutOfRange: a face index is outside" in w for w in warnings)
    assert any("/World/NotFinite: its points are not all finite" in w for w in warnings)
    assert any("/World/Skewed: its transform is projective" in w for w in warnings)
    assert any("/World/Flat: its transform is singular" in w for w in warnings)
    status, _ = run(capsys, "thumbnail", tmp_path / "broken.usda", "--out", tmp_path / "b.png", "--size", "32")
    assert status == 0
