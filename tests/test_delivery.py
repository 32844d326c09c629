"""Deliveries: metallic workflow, normal conventions, texture size, MaterialX and glTF (validated by
the MaterialX library and Khronos' glTF-Validator), on the example scene and usd-wg assets."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdShade

from matfuse_lab.data.procedural import procedural_maps
from matfuse_usd.delivery import Delivery
from matfuse_usd.delivery.texture_maps import resized, to_directx
from matfuse_usd.errors import OutputError
from matfuse_usd.maps import MaterialMaps
from matfuse_usd.preview.geometry import stage_meshes
from matfuse_usd.preview.thumbnail import render_stage
from matfuse_usd.textures import read_image
from matfuse_usd.usd.import_maps import import_maps
from matfuse_usd.usd.reader import read_requests
from matfuse_usd.usd.scene import open_scene
from matfuse_usd.usd.validate import added_errors
from matfuse_usd.usd.output_folder import write_output
from matfuse_usd.usd.writer import GeneratedMaterial

from .conftest import EXAMPLES, REPO, TEAPOT, TEXCOORD, VEHICLES

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`

VALIDATOR = REPO / ".venv" / "node" / "node_modules"


def _scene_output(example_scene, out, delivery, size=64):
    """The example scene's requests filled with procedural materials, a metal among them."""
    stage = open_scene(example_scene)
    seeds_and_families = {"/World/Floor": (3, "metal_plates"), "/World/Crate": (4, "bricks"),
                          "/World/Panel": (5, "wood_planks"), "/World/Plinth": (6, "painted_metal"),
                          "/World/Wall": (8, "cobblestones"), "/World/Pillar": (7, "marble")}
    generated = []
    for r in read_requests(stage).requests:
        seed, family = seeds_and_families[r.prim_path]
        generated.append(GeneratedMaterial(r, procedural_maps(seed, size, family)[0], {"model": "procedural"}))
    return stage, write_output(stage, out, generated, delivery), generated


def _texture_files(stage, material_path):
    files = {}
    for shader in UsdShade.Material(stage.GetPrimAtPath(material_path)).GetPrim().GetChildren():
        file_input = UsdShade.Shader(shader).GetInput("file")
        if file_input and UsdShade.Shader(shader).GetIdAttr().Get() == "UsdUVTexture":
            files[shader.GetName()] = file_input.Get().resolvedPath
    return files


def test_metallic_workflow_renders_like_the_specular_one(example_scene, tmp_path):
    source, spec_out, generated = _scene_output(example_scene, tmp_path / "spec", Delivery())
    _, metal_out, _ = _scene_output(example_scene, tmp_path / "metal", Delivery(workflow="metallic"))
    stage = Usd.Stage.Open(str(metal_out.root_layer))
    material = metal_out.materials[generated[0].request.prim_path]
    surface = UsdShade.Shader(stage.GetPrimAtPath(f"{material}/MatFuseSurface"))
    assert surface.GetInput("useSpecularWorkflow").Get() == 0
    assert surface.GetInput("metallic").GetConnectedSources()[0] and not surface.GetInput("specularColor")
    files = _texture_files(stage, material)
    assert set(files) == {"MatFuseBasecolor", "MatFuseNormal", "MatFuseRoughness", "MatFuseMetallic"}
    base, metallic, _ = generated[0].maps.to_metallic_roughness()  # metal plates: mostly metal
    np.testing.assert_allclose(read_image(files["MatFuseMetallic"]), metallic, atol=1 / 255)
    np.testing.assert_allclose(read_image(files["MatFuseBasecolor"]), base, atol=1 / 255)
    assert metallic.mean() > 0.5
    marble = next(g for g in generated if g.request.prim_path == "/World/Pillar")
    assert marble.maps.to_metallic_roughness()[1].max() < 0.05  # marble (F0 ~0.047) stays dielectric
    assert added_errors(source, stage) == []
    assert stage.GetPrimAtPath(material).GetCustomDataByKey("matfuse")["workflow"] == "metallic"
    a = render_stage(Usd.Stage.Open(str(spec_out.root_layer)), 128).image
    b = render_stage(stage, 128).image
    assert np.abs(a - b).mean() <= 0.02


def test_directx_normals_are_opengl_with_green_flipped_and_render_alike(example_scene, tmp_path):
    _, gl_out, generated = _scene_output(example_scene, tmp_path / "gl", Delivery())
    _, dx_out, _ = _scene_output(example_scene, tmp_path / "dx", Delivery(normal_convention="directx"))
    material = gl_out.materials[generated[1].request.prim_path]
    gl_stage, dx_stage = Usd.Stage.Open(str(gl_out.root_layer)), Usd.Stage.Open(str(dx_out.root_layer))
    gl_normal = read_image(_texture_files(gl_stage, material)["MatFuseNormal"])
    dx_normal = read_image(_texture_files(dx_stage, material)["MatFuseNormal"])
    np.testing.assert_allclose(dx_normal[..., 1], 1 - gl_normal[..., 1], atol=1 / 255)
    np.testing.assert_array_equal(dx_normal[..., [0, 2]], gl_normal[..., [0, 2]])
    assert dx_stage.GetPrimAtPath(material).GetCustomDataByKey("matfuse")["normalConvention"] == "directx"
    a, b = render_stage(gl_stage, 128).image, render_stage(dx_stage, 128).image
    assert np.abs(a - b).mean() < 0.005  # USD reads the flipped files back through scale and bias
    np.testing.assert_allclose(to_directx(to_directx(gl_normal)), gl_normal, atol=1e-6)  # its own inverse


def test_texture_size_resizes_and_still_tiles():
    """Resizing wraps: shifting the maps by whole texels before resizing equals shifting after it
    (so the edges meet as they did), and normals stay unit length."""
    maps = procedural_maps(4, 96, "leather")[0]
    shifted = MaterialMaps(**{name: np.roll(arr, (2, 4), axis=(0, 1)) for name, arr in maps.items()})
    for size in (48, 192):
        out, out_shifted = resized(maps, size), resized(shifted, size)
        assert out.resolution == (size, size)
        k = size // 48
        np.testing.assert_allclose(np.roll(out.diffuse, (k, 2 * k), axis=(0, 1)), out_shifted.diffuse, atol=1e-5)
        n = out.normal * 2 - 1
        np.testing.assert_allclose(np.linalg.norm(n, axis=2), 1, atol=1e-4)
    clamped = resized(maps, 192, tileable=False)
    assert not np.allclose(clamped.diffuse, out.diffuse, atol=1e-3)  # the clamp edge differs from the wrap
    with pytest.raises(ValueError, match="power of two"):
        Delivery(texture_size=300)
    with pytest.raises(ValueError, match="unknown workflow"):
        Delivery(workflow="glossy")


def test_mtlx_network_in_usd_and_document_valid(example_scene, tmp_path):
    import MaterialX as mx

    from matfuse_usd.delivery.mtlx import validate
    source, out, generated = _scene_output(example_scene, tmp_path / "out", Delivery(mtlx=True,
                                                                                  normal_convention="directx"))
    stage = Usd.Stage.Open(str(out.root_layer))
    # usd-core ships without USD's MaterialX plug-in, so its shader registry knows no ND_ ids; those
    # are checked against the MaterialX library's own node definitions below instead.
    unknown_mtlx = re.compile(r"^MissingShaderIdInRegistry: shaderId 'ND_\w+' specified on shader prim <[^>]+/MatFuseMtlx_")
    assert [e for e in added_errors(source, stage) if not unknown_mtlx.match(e)] == []
    library = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), library)
    usd_types = {"filename": "asset", "string": "string", "float": "float", "vector2": "float2",
                 "vector3": "vector3f", "color3": "color3f"}
    for prim in stage.Traverse():
        if prim.GetName().startswith("MatFuseMtlx_"):
            shader = UsdShade.Shader(prim)
            nodedef = library.getNodeDef(shader.GetIdAttr().Get())
            assert nodedef is not None, shader.GetIdAttr().Get()
            for usd_input in shader.GetInputs():
                mtlx_input = nodedef.getActiveInput(usd_input.GetBaseName())
                assert mtlx_input is not None and usd_types[mtlx_input.getType()] == str(usd_input.GetTypeName()), \
                    (prim.GetPath(), usd_input.GetBaseName())
    for g in generated:
        material = UsdShade.Material(stage.GetPrimAtPath(out.materials[g.request.prim_path]))
        shader = material.ComputeSurfaceSource("mtlx")[0]
        assert shader.GetIdAttr().Get() == "ND_open_pbr_surface_surfaceshader"
        assert material.ComputeSurfaceSource()[0].GetIdAttr().Get() == "UsdPreviewSurface"
        base = shader.GetInput("base_color").GetConnectedSources()[0][0].source
        file_attr = UsdShade.Shader(base).GetInput("file").GetAttr()
        assert file_attr.GetColorSpace() == "srgb_texture" and file_attr.Get().resolvedPath
    mtlx = out.root_layer.with_suffix(".mtlx")
    assert mtlx in out.extras
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(mtlx))
    validate(doc)  # raises with MaterialX's message when invalid
    materials = [n for n in doc.getNodes() if n.getCategory() == "surfacematerial"]
    assert len(materials) == len(generated)
    for image in (n for n in doc.getNodes() if n.getCategory() == "image"):
        assert (mtlx.parent / image.getInputValue("file")).is_file()
    # validate() can fail: a colour texture wired into a float input is refused.
    broken = doc.getNode(materials[0].getName().replace("_material", "_surface"))
    broken.getInput("base_metalness").setNodeName(materials[0].getName().replace("_material", "_basecolor_image"))
    with pytest.raises(ValueError, match="not valid"):
        validate(doc)


def _validate_glb(path) -> dict:
    if shutil.which("npm") is None or shutil.which("node") is None:
        pytest.skip("npm is not installed here, so Khronos' glTF-Validator is not either (make setup installs "
                    "it with npm)")
    assert (VALIDATOR / "gltf-validator").is_dir(), "make setup installs gltf-validator with npm"
    run = subprocess.run(["node", str(REPO / "tests" / "gltf_validator.mjs"), str(path)], capture_output=True,
                         text=True, check=True, env={"GLTF_VALIDATOR_HOME": str(VALIDATOR), "PATH": "/usr/bin:/bin"})
    return json.loads(run.stdout)


def test_gltf_scene_validates_and_round_trips(example_scene, tmp_path):
    import trimesh
    _, out, generated = _scene_output(example_scene, tmp_path / "out", Delivery(gltf=True, gltf_materials_only=True))
    glb = out.root_layer.with_suffix(".glb")
    report = _validate_glb(glb)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert "KHR_materials_specular" in report["extensionsUsed"]
    scene = trimesh.load(glb)
    meshes, _ = stage_meshes(Usd.Stage.Open(str(out.root_layer)))
    assert len(scene.graph.nodes_geometry) == sum(len(m.poses) for m in meshes)
    # Each material's base colour and metallic/roughness texture read back match the conversion.
    for g in generated:
        name = out.materials[g.request.prim_path].rsplit("/", 1)[-1]
        single = trimesh.load(out.root_layer.parent / "materials" / f"{name}.glb")
        assert _validate_glb(out.root_layer.parent / "materials" / f"{name}.glb")["issues"]["numErrors"] == 0
        material = next(iter(single.geometry.values())).visual.material
        base, metallic, roughness = g.maps.to_metallic_roughness()
        np.testing.assert_allclose(np.asarray(material.baseColorTexture)[..., :3] / 255, base, atol=1.5 / 255)
        orm = np.asarray(material.metallicRoughnessTexture) / 255
        np.testing.assert_allclose(orm[..., 1:2], roughness, atol=1.5 / 255)
        np.testing.assert_allclose(orm[..., 2:3], metallic, atol=1.5 / 255)


@pytest.mark.parametrize("scene,prim", [
    (TEAPOT, "/Teapot"),
    (VEHICLES, "/vehicleVariant/tractorFullAsset/tractor/geo/tractor/_2_redMax"),
    (TEXCOORD, "/Asset/Scenes/Scene/TopLeftObj/TopLeftMesh/submesh"),
])
def test_usd_wg_assets_deliver_to_glb_and_mtlx(tmp_path, scene, prim):
    """Every delivery at once on real assets: the .glb keeps their meshes and bounds, the .mtlx is
    valid, the metallic USD adds no validation error (beyond usd-core's unknown ND_ ids)."""
    import MaterialX as mx
    import trimesh

    from matfuse_usd.delivery.mtlx import validate
    out = import_maps(open_scene(scene), EXAMPLES / "materials" / "bricks", prim, tmp_path / "out",
                      delivery=Delivery(gltf=True, mtlx=True, workflow="metallic", normal_convention="directx"))
    unknown_mtlx = re.compile(r"^MissingShaderIdInRegistry: shaderId 'ND_\w+' specified on shader prim <[^>]+/MatFuseMtlx_")
    errors = added_errors(Usd.Stage.Open(str(scene)), Usd.Stage.Open(str(out.root_layer)))
    assert [e for e in errors if not unknown_mtlx.match(e)] == []
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(out.root_layer.with_suffix(".mtlx")))
    validate(doc)
    glb = out.root_layer.with_suffix(".glb")
    report = _validate_glb(glb)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    stage = Usd.Stage.Open(str(out.root_layer))
    meshes, _ = stage_meshes(stage)
    loaded = trimesh.load(glb, force="scene")
    assert len(loaded.graph.nodes_geometry) == sum(len(m.poses) for m in meshes)
    corners = []
    for m in meshes:
        p = m.positions[np.unique(m.triangles)]
        for pose in m.poses:
            corners.append(p @ pose[:3, :3].T + pose[:3, 3])
    corners = np.concatenate(corners) * UsdGeom.GetStageMetersPerUnit(stage)
    np.testing.assert_allclose(loaded.bounds, [corners.min(0), corners.max(0)], rtol=1e-4, atol=1e-5)
    from matfuse_usd.delivery.export import export_library
    folder, = export_library(out.root_layer, tmp_path / "library")
    assert {"material.json", f"{folder.name}.mtlx", f"{folder.name}.glb", "normal_directx.png"} <= \
        {p.name for p in folder.iterdir()}
    np.testing.assert_allclose(read_image(folder / "diffuse.png"),
                               read_image(EXAMPLES / "materials" / "bricks" / "diffuse.png")[..., :3], atol=0.03)


def test_cli_delivery_flags(example_scene, tmp_path, capsys):
    from matfuse_usd.cli import main
    with pytest.raises(SystemExit) as exit_info:
        main(["generate", str(example_scene), "--out", str(tmp_path / "o"), "--texture-size", "300"])
    assert exit_info.value.code == 2 and "300 is not a power of two" in capsys.readouterr().err
    code = main(["import-maps", str(EXAMPLES / "materials" / "bricks"), "--scene", str(example_scene),
                 "--prim", "/World/Floor", "--out", str(tmp_path / "maps"), "--format", "png16"])
    assert code == 0
    texture = next((tmp_path / "maps" / "textures").glob("Floor_diffuse.*.png"))
    import OpenImageIO as oiio
    assert oiio.ImageInput.open(str(texture)).spec().format == oiio.UINT16
    assert Delivery(mtlx=True).texture_names == ("diffuse", "basecolor", "normal", "roughness", "specular", "metallic")


def test_export_library_from_a_metallic_directx_output(example_scene, tmp_path):
    import MaterialX as mx

    from matfuse_usd.delivery.export import export_library
    from matfuse_usd.delivery.mtlx import validate
    _, out, generated = _scene_output(example_scene, tmp_path / "out",
                                      Delivery(workflow="metallic", normal_convention="directx"))
    folders = export_library(out.root_layer, tmp_path / "lib")
    assert sorted(f.name for f in folders) == sorted(out.materials[g.request.prim_path].rsplit("/", 1)[-1]
                                                     for g in generated)
    for g in generated:
        folder = tmp_path / "lib" / out.materials[g.request.prim_path].rsplit("/", 1)[-1]
        info = json.loads((folder / "material.json").read_text())
        assert all((folder / f["name"]).stat().st_size == f["size"] for f in info["files"].values())
        assert info["provenance"]["workflow"] == "metallic" and info["provenance"]["model"] == "procedural"
        # Read back through the metallic, DirectX files: the normals exactly, the colours closely.
        np.testing.assert_allclose(read_image(folder / "normal.png"), g.maps.normal, atol=1.01 / 255)
        np.testing.assert_allclose(read_image(folder / "normal_directx.png")[..., 1], 1 - g.maps.normal[..., 1],
                                   atol=1.01 / 255)
        np.testing.assert_allclose(read_image(folder / "roughness.png")[..., 0], g.maps.roughness[..., 0],
                                   atol=1.01 / 255)
        assert np.abs(read_image(folder / "diffuse.png") - g.maps.diffuse).mean() < 0.03
        doc = mx.createDocument()
        mx.readFromXmlFile(doc, str(folder / info["files"]["mtlx"]["name"]))
        validate(doc)
        assert _validate_glb(folder / info["files"]["glb"]["name"])["issues"]["numErrors"] == 0
    again = export_library(out.root_layer, tmp_path / "lib")  # replaces, leaves nothing behind
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == sorted(f.name for f in again)
    single = export_library(EXAMPLES / "materials" / "bricks", tmp_path / "one")
    assert [f.name for f in single] == ["bricks"] and (single[0] / "bricks.glb").is_file()


def test_a_rerun_without_a_delivery_removes_its_stale_files(example_scene, tmp_path):
    """The .mtlx of an earlier run names textures the rerun's garbage collection removes, so it
    goes with them; the same for the .glb. A .mtlx the source scene uses is never touched."""
    out = tmp_path / "out"
    _, first, _ = _scene_output(example_scene, out, Delivery(mtlx=True, gltf=True), size=32)
    assert {p.suffix for p in first.extras} == {".mtlx", ".glb"}
    _, second, _ = _scene_output(example_scene, out, Delivery(), size=32)
    assert second.extras == [] and not (out / "scene.mtlx").exists() and not (out / "scene.glb").exists()
    # An output folder beside the source: a look.mtlx that look.usdc references is the source's, kept.
    own = example_scene.with_name("look.mtlx")
    own.write_text("<?xml version=\"1.0\"?>\n<materialx version=\"1.38\"/>\n")
    source = Usd.Stage.Open(str(example_scene))
    UsdGeom.Xform.Define(source, "/World/Looks").GetPrim().GetReferences().AddReference("./look.mtlx")
    look = example_scene.with_name("look.usdc")
    source.GetRootLayer().Export(str(look))
    _scene_output(look, example_scene.parent, Delivery(), size=32)
    assert own.is_file() and (example_scene.parent / "look.usda").is_file()
    # ... and a scene.usda there that is not an output (the scene the .usdc came from) is never replaced.
    scene = example_scene.with_suffix(".usdc")
    source.GetRootLayer().Export(str(scene))
    before = example_scene.read_bytes()
    with pytest.raises(OutputError, match="scene.usda: exists and is not an output of matfuse-usd"):
        _scene_output(scene, example_scene.parent, Delivery(), size=32)
    assert example_scene.read_bytes() == before
