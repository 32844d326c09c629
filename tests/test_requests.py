import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd.request import MaterialRequest, RequestError
from matfuse_usd.textures import read_image, write_image
from matfuse_usd.usd.reader import read_requests

from .conftest import EXAMPLES


def scene_with(tmp_path, author, name="scene.usda", apply_schema=True):
    """A saved scene with /World/Box (Mesh) and /World/Looks/Mat (Material); `author(stage, box)` adds to it."""
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    box = UsdGeom.Mesh.Define(stage, "/World/Box").GetPrim()
    UsdShade.Material.Define(stage, "/World/Looks/Mat")
    if apply_schema:
        box.ApplyAPI("MatFuseRequestAPI")
    author(stage, box)
    stage.GetRootLayer().Save()
    return Usd.Stage.Open(str(path)), path


def set_attr(prim, name, type_name, value):
    prim.CreateAttribute(f"matfuse:{name}", type_name).Set(value)


def one_error(tmp_path, author, apply_schema=True):
    stage, path = scene_with(tmp_path, author, apply_schema=apply_schema)
    scan = read_requests(stage)
    assert not scan.requests and len(scan.errors) == 1
    err = scan.errors[0]
    assert str(path) in str(err) and "/World/Box" in str(err) and "\n" not in str(err)
    return err


def test_example_scene_requests():
    scan = read_requests(Usd.Stage.Open(str(EXAMPLES / "scene.usda")))
    assert not scan.errors
    by_prim = {r.prim_path: r for r in scan.requests}
    assert set(by_prim) == {"/World/Floor", "/World/Crate", "/World/Panel", "/World/Plinth", "/World/Wall",
                            "/World/Pillar"}
    assert by_prim["/World/Wall"].photo.endswith("requests/photo.png") and by_prim["/World/Wall"].resolution == 256
    assert by_prim["/World/Floor"].prompt == "worn red bricks with grey mortar" and by_prim["/World/Floor"].seed == 7
    assert by_prim["/World/Panel"].sketch.endswith("requests/sketch.png")
    assert by_prim["/World/Plinth"].image.endswith("requests/reference.png")
    edit = by_prim["/World/Pillar"]
    assert edit.is_edit and edit.edit_maps == ("diffuse",) and edit.edit_source == "/World/Looks/Stone"
    assert set(edit.edit_source_maps) == {"diffuse", "normal", "roughness", "specular"}
    assert edit.edit_mask.endswith("requests/mask.png")
    # Defaults from the schema where nothing is authored.
    assert by_prim["/World/Crate"].resolution == 256 and by_prim["/World/Crate"].steps == 8
    assert by_prim["/World/Crate"].guidance_scale == 5.0 and by_prim["/World/Crate"].tileable
    assert by_prim["/World/Crate"].sampler == "dpmpp-2m"


def test_palette_linear_is_converted_to_srgb_and_hex_accepted(tmp_path):
    def author(stage, box):
        set_attr(box, "palette", Sdf.ValueTypeNames.Color3fArray, [(0.214041, 0.0, 1.0)])
        set_attr(box, "palette:hex", Sdf.ValueTypeNames.StringArray, ["#ff8000"])
    stage, _ = scene_with(tmp_path, author)
    (req,) = read_requests(stage).requests
    np.testing.assert_allclose(req.palette[0], (0.5, 0.0, 1.0), atol=1e-4)
    np.testing.assert_allclose(req.palette[1], (1.0, 128 / 255, 0.0), atol=1e-6)


def test_palette_colour_space_metadata_is_honoured(tmp_path):
    def author(stage, box):
        attr = box.CreateAttribute("matfuse:palette", Sdf.ValueTypeNames.Color3fArray)
        attr.Set([(0.5, 0.25, 0.125)])
        attr.SetColorSpace("srgb_rec709_scene")
    stage, _ = scene_with(tmp_path, author)
    (req,) = read_requests(stage).requests
    np.testing.assert_allclose(req.palette[0], (0.5, 0.25, 0.125), atol=1e-6)


def test_plain_attributes_without_the_schema_are_requests(tmp_path):
    """A DCC without the plug-in authors plain namespaced attributes."""
    stage, _ = scene_with(tmp_path, lambda s, b: set_attr(b, "prompt", Sdf.ValueTypeNames.String, "rust"),
                          apply_schema=False)
    (req,) = read_requests(stage).requests
    assert req.prompt == "rust" and req.resolution == 256


def test_request_on_material_means_fill(tmp_path):
    def author(stage, box):
        box.RemoveAPI("MatFuseRequestAPI")
        set_attr(stage.GetPrimAtPath("/World/Looks/Mat"), "prompt", Sdf.ValueTypeNames.String, "marble")
    stage, _ = scene_with(tmp_path, author)
    (req,) = read_requests(stage).requests
    assert req.target == "material" and req.prim_path == "/World/Looks/Mat"


def test_missing_sketch(tmp_path):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "sketch", Sdf.ValueTypeNames.Asset, "./nope.png"))
    assert err.attribute == "matfuse:sketch" and "file not found: ./nope.png" in str(err)


def test_unreadable_sketch(tmp_path):
    (tmp_path / "bad.png").write_bytes(b"\x89PNG garbage")
    err = one_error(tmp_path, lambda s, b: set_attr(b, "sketch", Sdf.ValueTypeNames.Asset, "./bad.png"))
    assert err.attribute == "matfuse:sketch" and "unreadable image ./bad.png" in str(err)


def test_too_many_palette_colours(tmp_path):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "palette", Sdf.ValueTypeNames.Color3fArray, [(0.1,) * 3] * 6))
    assert err.attribute == "matfuse:palette" and "6 colours given, at most 5" in str(err)


def test_palette_out_of_range(tmp_path):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "palette", Sdf.ValueTypeNames.Color3fArray, [(1.5, 0, 0)]))
    assert err.attribute == "matfuse:palette" and "outside [0, 1]" in str(err)


def test_bad_hex_colour(tmp_path):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "palette:hex", Sdf.ValueTypeNames.StringArray, ["#12345"]))
    assert err.attribute == "matfuse:palette:hex" and "#rrggbb" in str(err)


def test_resolution_not_multiple_of_8(tmp_path):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "resolution", Sdf.ValueTypeNames.Int, 250))
    assert err.attribute == "matfuse:resolution" and "multiple of 8" in str(err)


def test_resolution_above_cap(tmp_path):
    stage, _ = scene_with(tmp_path, lambda s, b: set_attr(b, "resolution", Sdf.ValueTypeNames.Int, 1024))
    (err,) = read_requests(stage, max_resolution=512).errors
    assert err.attribute == "matfuse:resolution" and "above the cap of 512" in str(err)
    assert read_requests(stage, max_resolution=2048).requests


def test_extent_is_read_as_a_number(tmp_path):
    stage, _ = scene_with(tmp_path, lambda s, b: set_attr(b, "extent", Sdf.ValueTypeNames.Int, 4))
    (request,) = read_requests(stage).requests
    assert request.extent == 4.0 and isinstance(request.extent, float)
    stage, _ = scene_with(tmp_path, lambda s, b: None, name="default.usda")
    assert read_requests(stage).requests[0].extent == 1.0  # the schema's fallback


@pytest.mark.parametrize("value", [0.0, -1.0, 65.0, float("nan")])
def test_extent_out_of_range(tmp_path, value):
    err = one_error(tmp_path, lambda s, b: set_attr(b, "extent", Sdf.ValueTypeNames.Float, value))
    assert err.attribute == "matfuse:extent"


def test_unknown_edit_map(tmp_path):
    def author(stage, box):
        set_attr(box, "edit:maps", Sdf.ValueTypeNames.TokenArray, ["albedo"])
        box.CreateRelationship("matfuse:edit:source").SetTargets(["/World/Looks/Mat"])
    err = one_error(tmp_path, author)
    assert err.attribute == "matfuse:edit:maps" and "unknown map 'albedo'" in str(err)


def test_edit_source_not_a_material(tmp_path):
    def author(stage, box):
        set_attr(box, "edit:maps", Sdf.ValueTypeNames.TokenArray, ["diffuse"])
        box.CreateRelationship("matfuse:edit:source").SetTargets(["/World"])
    err = one_error(tmp_path, author)
    assert err.attribute == "matfuse:edit:source" and "/World is not a Material (Xform)" in str(err)


def test_edit_source_without_textures(tmp_path):
    def author(stage, box):
        set_attr(box, "edit:maps", Sdf.ValueTypeNames.TokenArray, ["diffuse"])
        box.CreateRelationship("matfuse:edit:source").SetTargets(["/World/Looks/Mat"])
    err = one_error(tmp_path, author)
    assert err.attribute == "matfuse:edit:source" and "no diffuse texture" in str(err)


def test_wrong_value_type(tmp_path):
    """Without the plug-in nothing stops a DCC from authoring the wrong type."""
    err = one_error(tmp_path, lambda s, b: set_attr(b, "seed", Sdf.ValueTypeNames.String, "seven"),
                    apply_schema=False)
    assert err.attribute == "matfuse:seed" and "expected an int, got string" in str(err)


def test_error_names_the_layer_that_authored_it(tmp_path):
    """An opinion from a sublayer is reported against that sublayer's file."""
    sub = Sdf.Layer.CreateNew(str(tmp_path / "requests.usda"))
    spec = Sdf.CreatePrimInLayer(sub, "/World/Box")
    spec.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(spec, "matfuse:resolution", Sdf.ValueTypeNames.Int).default = 100
    sub.Save()
    stage, path = scene_with(tmp_path, lambda s, b: s.GetRootLayer().subLayerPaths.append("./requests.usda"))
    (err,) = read_requests(stage).errors
    assert str(tmp_path / "requests.usda") in str(err)


def test_one_bad_request_does_not_stop_the_others(tmp_path):
    def author(stage, box):
        set_attr(box, "resolution", Sdf.ValueTypeNames.Int, 7)
        other = UsdGeom.Mesh.Define(stage, "/World/Other").GetPrim()
        set_attr(other, "prompt", Sdf.ValueTypeNames.String, "granite")
    stage, _ = scene_with(tmp_path, author)
    scan = read_requests(stage)
    assert [r.prim_path for r in scan.requests] == ["/World/Other"] and len(scan.errors) == 1


def test_request_inside_an_instance_is_an_error(tmp_path):
    proto = tmp_path / "asset.usda"
    layer = Usd.Stage.CreateNew(str(proto))
    layer.SetDefaultPrim(UsdGeom.Xform.Define(layer, "/Asset").GetPrim())
    set_attr(UsdGeom.Mesh.Define(layer, "/Asset/Geo").GetPrim(), "prompt", Sdf.ValueTypeNames.String, "tin")
    layer.GetRootLayer().Save()

    def author(stage, box):
        box.RemoveAPI("MatFuseRequestAPI")
        inst = stage.DefinePrim("/World/Instance")
        inst.GetReferences().AddReference("./asset.usda")
        inst.SetInstanceable(True)
    stage, _ = scene_with(tmp_path, author)
    (err,) = read_requests(stage).errors
    assert "/World/Instance/Geo" in str(err) and "inside an instance" in str(err)


def test_material_request_validates_directly():
    with pytest.raises(RequestError, match="multiple of 8"):
        MaterialRequest(resolution=12, prim_path="/A")
    a = MaterialRequest(prompt="x", prim_path="/A")
    b = MaterialRequest(prompt="x", prim_path="/B")
    assert a.content_hash() == b.content_hash()  # where it sits does not change what is generated
    assert a.content_hash() != MaterialRequest(prompt="x", seed=1).content_hash()


def test_photo_request_is_the_photos_size_unless_a_resolution_is_authored(tmp_path):
    rgba16 = write_image(tmp_path / "photo.png", np.full((48, 48, 4), 0.5, np.float32), fmt="png16")

    def author(stage, box):
        set_attr(box, "photo", Sdf.ValueTypeNames.Asset, str(rgba16))
        set_attr(box, "image:mode", Sdf.ValueTypeNames.Token, "embedding")
        other = UsdGeom.Mesh.Define(stage, "/World/Other").GetPrim()
        set_attr(other, "photo", Sdf.ValueTypeNames.Asset, str(rgba16))
        set_attr(other, "resolution", Sdf.ValueTypeNames.Int, 128)
    stage, _ = scene_with(tmp_path, author)
    scan = read_requests(stage)
    assert not scan.errors, scan.errors
    by_prim = {r.prim_path: r for r in scan.requests}
    box, other = by_prim["/World/Box"], by_prim["/World/Other"]
    assert box.is_photo and box.photo == str(rgba16) and box.resolution == 48  # the schema's 256 is a fallback
    assert box.image_mode == "embedding" and box.regenerated_maps == ("normal", "roughness", "specular")
    assert other.resolution == 128
    assert box.content_hash() != MaterialRequest(photo=str(rgba16), resolution=48).content_hash()  # the mode counts
    # a photo above the cap with no resolution authored names the photo, not an attribute never set
    capped = read_requests(stage, max_resolution=40)
    box_error = next(e for e in capped.errors if e.prim == "/World/Box")
    assert box_error.attribute == "matfuse:photo" and "48 px material, above the resolution cap of 40" in str(box_error)


@pytest.mark.parametrize("fit, side", [("crop", 32), ("mirror", 48)])
def test_a_photo_that_is_not_square_is_cropped_or_mirrored_to_a_square(tmp_path, fit, side):
    from matfuse_usd.request import read_inputs
    y, x = np.mgrid[0:32, 0:48].astype(np.float32)
    wide = write_image(tmp_path / "wide.png", np.stack([x / 47, y / 31, np.zeros_like(x)], axis=2), fmt="png16")

    def author(stage, box):
        set_attr(box, "photo", Sdf.ValueTypeNames.Asset, str(wide))
        if fit != "crop":  # crop is the default
            set_attr(box, "photo:fit", Sdf.ValueTypeNames.Token, fit)
    stage, _ = scene_with(tmp_path, author)
    (request,) = read_requests(stage).requests
    assert request.resolution == side and request.photo_fit == fit
    photo = read_inputs(request).photo
    stored = read_image(wide)[..., :3]
    assert photo.shape == (side, side, 3)
    if fit == "crop":
        assert np.array_equal(photo, stored[:, 8:40])  # the centre square
    else:
        assert np.array_equal(photo[8:40], stored) and np.array_equal(photo[:8], stored[7::-1])  # mirrored out


@pytest.mark.parametrize("case, expected", [
    ("missing", "file not found: missing.png"),
    ("not_an_image", "unreadable image"),
    ("too_large", "above the cap of"),
    ("not_square", "unknown value 'stretch'"),
    ("odd_size", "not a multiple of 8"),
    ("with_edit", "cannot also edit"),
    ("bad_mode", "unknown mode 'both'"),
])
def test_bad_photo_is_one_line_naming_file_prim_and_attribute(tmp_path, case, expected):
    files = {"not_an_image": tmp_path / "notes.png", "too_large": tmp_path / "big.png",
             "not_square": tmp_path / "wide.png", "odd_size": tmp_path / "odd.png"}
    files["not_an_image"].write_text("not a picture")
    write_image(files["too_large"], np.zeros((300, 300, 3), np.float32))
    write_image(files["not_square"], np.zeros((32, 48, 3), np.float32))
    write_image(files["odd_size"], np.zeros((36, 36, 3), np.float32))
    good = write_image(tmp_path / "good.png", np.zeros((32, 32, 3), np.float32))

    def author(stage, box):
        path = {"missing": "missing.png"}.get(case, str(files.get(case, good)))
        set_attr(box, "photo", Sdf.ValueTypeNames.Asset, path)
        if case == "with_edit":
            set_attr(box, "edit:maps", Sdf.ValueTypeNames.TokenArray, ["normal"])
            box.CreateRelationship("matfuse:edit:source").SetTargets(["/World/Looks/Mat"])
        if case == "bad_mode":
            set_attr(box, "image:mode", Sdf.ValueTypeNames.Token, "both")
        if case == "not_square":
            set_attr(box, "photo:fit", Sdf.ValueTypeNames.Token, "stretch")
        fine = UsdGeom.Mesh.Define(stage, "/World/Fine").GetPrim()  # the scene's other request still reads
        set_attr(fine, "prompt", Sdf.ValueTypeNames.String, "oak")
    stage, path = scene_with(tmp_path, author)
    scan = read_requests(stage, max_image_pixels=256 * 256)
    assert [r.prim_path for r in scan.requests] == ["/World/Fine"]
    err = str(scan.errors[0])
    assert expected in err and str(path) in err and "/World/Box" in err and "\n" not in err, err
    attribute = "matfuse:image:mode" if case == "bad_mode" else "matfuse:edit" if case == "with_edit" else "matfuse:photo"
    assert attribute in err, err


def test_a_photos_bytes_are_part_of_its_cache_key(tmp_path):
    path = write_image(tmp_path / "photo.png", np.full((16, 16, 3), 0.25, np.float32))
    before = MaterialRequest(photo=str(path), resolution=16).content_hash()
    write_image(path, np.full((16, 16, 3), 0.5, np.float32))
    assert MaterialRequest(photo=str(path), resolution=16).content_hash() != before


@pytest.mark.parametrize("size, refused", [(96, False), (100, True)])
def test_an_edit_runs_at_its_source_maps_size(tmp_path, size, refused):
    """The reader gives an edit its source's size (the pipeline batches by it without reading a
    map); source maps that no model can sample are refused there, naming the texture."""
    import shutil
    shutil.copytree(EXAMPLES, tmp_path / "ex", ignore=shutil.ignore_patterns("farm", "*.py"))
    for name, channels in (("diffuse", 3), ("normal", 3), ("roughness", 1), ("specular", 3)):
        write_image(tmp_path / "ex" / "materials" / "stone" / f"{name}.png", np.full((size, size, channels), 0.5))
    scan = read_requests(Usd.Stage.Open(str(tmp_path / "ex" / "scene.usda")))
    if refused:
        (err,) = scan.errors
        assert err.prim == "/World/Pillar" and err.attribute == "matfuse:edit:source"
        assert "diffuse.png is 100x100" in str(err) and "multiple of 8" in str(err)
    else:
        (edit,) = [r for r in scan.requests if r.is_edit]
        assert edit.resolution == size


def test_ddim_at_every_timestep_is_refused_with_the_attribute():
    """DDIM's timesteps are 1 + multiples of the stride: 1,000 steps would step past the schedule."""
    with pytest.raises(RequestError, match="DDIM runs at most 999 steps") as err:
        MaterialRequest(prompt="slate", sampler="ddim", steps=1000, prim_path="/World/Floor")
    assert "matfuse:steps" in str(err.value) and "/World/Floor" in str(err.value)
    MaterialRequest(prompt="slate", sampler="dpmpp-2m", steps=1000)
    MaterialRequest(prompt="slate", sampler="ddim", steps=999)
