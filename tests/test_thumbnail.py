"""Scene thumbnails rendered for real (pyrender over OSMesa) on the usd-wg assets."""

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdMedia, UsdShade

from matfuse_usd.preview.thumbnail import ThumbnailError, render_stage, thumbnail_for_output
from matfuse_usd.textures import read_image, write_image
from matfuse_usd.usd.import_maps import import_maps
from matfuse_usd.usd.scene import open_scene

from .conftest import EXAMPLES, TEAPOT, TEXCOORD, VEHICLES

BACKGROUND = np.array([0.22, 0.23, 0.25])


def chroma(rgb):
    rgb = np.asarray(rgb, float)
    return rgb / max(rgb.sum(), 1e-6)


def world_centroid(stage, path):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
    pts = np.asarray(mesh.GetPointsAttr().Get(), float)
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(mesh.GetPrim())).T
    return (np.concatenate([pts, np.ones((len(pts), 1))], 1) @ world.T)[:, :3].mean(0)


def test_texture_coordinates_each_quad_shows_its_corner():
    """Render luminance across each quad correlates with the template at that quad's st, and not with
    the template mirrored in s or t: a flipped axis fails."""
    from scipy.ndimage import gaussian_filter
    stage = Usd.Stage.Open(str(TEXCOORD))
    frame = render_stage(stage, 512)
    template = read_image(TEXCOORD.parent / "TextureCoordinateTemplate.png")[..., :3].mean(axis=2)
    template = gaussian_filter(template, 3)
    shown = gaussian_filter(frame.image.mean(axis=2), 1)
    h, w = template.shape
    for name in ("TopLeft", "TopRight", "BottomLeft", "BottomRight"):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/Asset/Scenes/Scene/{name}Obj/{name}Mesh/submesh"))
        pts = np.asarray(mesh.GetPointsAttr().Get(), float)
        world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(mesh.GetPrim())).T
        pts = (np.concatenate([pts, np.ones((len(pts), 1))], 1) @ world.T)[:, :3]
        st = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st0").Get(), float)
        to_world = np.linalg.lstsq(np.concatenate([st, np.ones((4, 1))], 1), pts, rcond=None)[0]  # st -> world
        lo, hi = st.min(0), st.max(0)
        u, v = np.meshgrid(np.linspace(lo[0], hi[0], 40)[2:-2], np.linspace(lo[1], hi[1], 40)[2:-2])
        uv = np.stack([u.ravel(), v.ravel()], 1)
        xy = frame.project(np.concatenate([uv, np.ones((len(uv), 1))], 1) @ to_world).astype(int)
        seen = shown[xy[:, 1], xy[:, 0]]

        def template_at(uv):
            return template[np.clip(((1 - uv[:, 1]) * h).astype(int), 0, h - 1), np.clip((uv[:, 0] * w).astype(int), 0, w - 1)]
        correct = np.corrcoef(seen, template_at(uv))[0, 1]
        # Mirrored within the quad, and the whole texture mirrored (which shows the opposite corner's
        # look-alike checkers, but its text upside down): the right mapping must beat every one.
        wrong = {"s mirrored": np.stack([lo[0] + hi[0] - uv[:, 0], uv[:, 1]], 1),
                 "t mirrored": np.stack([uv[:, 0], lo[1] + hi[1] - uv[:, 1]], 1),
                 "s flipped": np.stack([1 - uv[:, 0], uv[:, 1]], 1), "t flipped": np.stack([uv[:, 0], 1 - uv[:, 1]], 1)}
        others = {k: np.corrcoef(seen, template_at(v))[0, 1] for k, v in wrong.items()}
        print(name, "correlation", round(correct, 3), {k: round(v, 3) for k, v in others.items()})
        assert correct > 0.6 and all(correct > v + 0.02 for v in others.values())


@pytest.mark.parametrize("variant", ["Utah", "Fancy"])
def test_teapot_is_neither_empty_nor_flat(tmp_path, variant):
    stage = Usd.Stage.Open(str(TEAPOT))
    stage.GetPrimAtPath("/Teapot").GetVariantSets().GetVariantSet("modelVariant").SetVariantSelection(variant)
    image = render_stage(stage, 256).image
    foreground = np.abs(image - BACKGROUND).sum(axis=2) > 0.03
    coverage = foreground.mean()
    contrast = image[foreground].mean(axis=1).std()
    print(variant, "coverage", round(coverage, 3), "contrast", round(float(contrast), 3))
    assert coverage > 0.1 and contrast > 0.05


def test_vehicle_body_has_its_material_colour():
    stage = Usd.Stage.Open(str(VEHICLES))
    frame = render_stage(stage, 384)
    subset = stage.GetPrimAtPath("/vehicleVariant/tractorFullAsset/tractor/geo/tractor/_2_redMax")
    material, _ = UsdShade.MaterialBindingAPI(subset).ComputeBoundMaterial()
    shader = material.ComputeSurfaceSource()[0]
    diffuse = shader.GetInput("diffuseColor")
    if diffuse.HasConnectedSource():  # the kit's colours are solid-colour textures
        texture = UsdShade.Shader(diffuse.GetConnectedSources()[0][0].source.GetPrim())
        colour = read_image(texture.GetInput("file").Get().resolvedPath)[..., :3].reshape(-1, 3).mean(0)
    else:
        colour = np.asarray(diffuse.Get(), float)
    mesh = UsdGeom.Mesh(subset.GetParent())
    pts = np.asarray(mesh.GetPointsAttr().Get(), float)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = np.asarray(UsdGeom.Subset(subset).GetIndicesAttr().Get())
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(mesh.GetPrim())).T
    centres = np.array([pts[idx[starts[f]:starts[f] + counts[f]]].mean(0) for f in faces])
    centres = (np.concatenate([centres, np.ones((len(centres), 1))], 1) @ world.T)[:, :3]
    xy = frame.project(centres).astype(int)
    inside = (xy >= 0).all(1) & (xy < 384).all(1)
    seen = frame.image[xy[inside, 1], xy[inside, 0]]
    close = [np.abs(chroma(s) - chroma(colour)).sum() < 0.15 for s in seen]
    print("body faces sampled", len(seen), "with the material's colour", np.mean(close))
    assert np.mean(close) > 0.5


def test_normal_map_conventions_render_the_same(tmp_path):
    """The same bumps stored two ways (plain, and green flipped with scale/bias to match) render alike."""
    size = 128
    y, x = np.mgrid[0:size, 0:size] / size
    height = 0.5 + 0.5 * np.sin(x * np.pi * 8) * np.sin(y * np.pi * 8)
    dx = np.gradient(height, axis=1) * 12
    dy = -np.gradient(height, axis=0) * 12
    n = np.stack([-dx, -dy, np.ones_like(dx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    plain = n * 0.5 + 0.5
    flipped = plain.copy()
    flipped[..., 1] = 1 - flipped[..., 1]
    write_image(tmp_path / "plain.png", plain)
    write_image(tmp_path / "flipped.png", flipped)
    images = []
    for name, scale, bias in (("plain", (2, 2, 2, 1), (-1, -1, -1, 0)), ("flipped", (2, -2, 2, 1), (-1, 1, -1, 0))):
        stage = Usd.Stage.CreateNew(str(tmp_path / f"{name}.usda"))
        mesh = UsdGeom.Mesh.Define(stage, "/Plane")
        mesh.CreatePointsAttr([(-1, 0, 1), (1, 0, 1), (1, 0, -1), (-1, 0, -1)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
        material = UsdShade.Material.Define(stage, "/Looks/Bump")
        surface = UsdShade.Shader.Define(stage, "/Looks/Bump/Surface")
        surface.CreateIdAttr("UsdPreviewSurface")
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.6, 0.6, 0.6))
        surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.4)
        reader = UsdShade.Shader.Define(stage, "/Looks/Bump/St")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, "/Looks/Bump/Normal")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{name}.png")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.CreateOutput("result", Sdf.ValueTypeNames.Float2))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(scale)
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(bias)
        surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
            tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
        material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
        stage.GetRootLayer().Save()
        images.append(render_stage(stage, 256).image)
    plain_img, flipped_img = images
    diff = np.abs(plain_img - flipped_img)
    bumps = np.abs(plain_img - plain_img.mean(axis=(0, 1))).mean()
    print("max diff", diff.max(), "mean diff", diff.mean(), "bump contrast", bumps)
    assert bumps > 0.02  # the bumps are visible at all
    assert diff.mean() < 0.002 and np.quantile(diff, 0.999) <= 3 / 255


def test_generated_output_thumbnail_registered_source_unchanged(example_scene, tmp_path):
    before = example_scene.read_bytes()
    out = import_maps(open_scene(example_scene), EXAMPLES / "materials" / "bricks", "/World/Floor", tmp_path / "out")
    image = thumbnail_for_output(out, size=128)
    assert image.is_file() and read_image(image).shape == (128, 128, 3)
    stage = Usd.Stage.Open(str(out.root_layer))
    thumbs = UsdMedia.AssetPreviewsAPI(stage.GetDefaultPrim()).GetDefaultThumbnails()
    assert thumbs.defaultImage.resolvedPath == str(image)
    assert example_scene.read_bytes() == before
    materials = Sdf.Layer.FindOrOpen(str(out.materials_layer))
    assert "AssetPreviewsAPI" not in materials.ExportToString()  # authored in the root layer only


def test_no_geometry_and_size_cap_are_clear_errors():
    empty = Usd.Stage.CreateInMemory()
    UsdGeom.Xform.Define(empty, "/Nothing")
    with pytest.raises(ThumbnailError, match="no renderable geometry"):
        render_stage(empty, 64)
    with pytest.raises(ThumbnailError, match="outside 16..4096"):
        render_stage(Usd.Stage.Open(str(TEAPOT)), 8192)


def test_unreadable_texture_renders_its_fallback(tmp_path):
    scene = tmp_path / "broken.usda"
    out = import_maps(open_scene(EXAMPLES / "scene.usda"), EXAMPLES / "materials" / "bricks", "/World/Floor",
                      tmp_path / "out")
    (diffuse,) = (out.root_layer.parent / "textures").glob("Floor_diffuse.*.png")
    diffuse.write_bytes(b"broken")
    frame = render_stage(Usd.Stage.Open(str(out.root_layer)), 64)
    assert any(diffuse.name in w for w in frame.warnings)
    assert not scene.exists()


def test_4k_maps_are_drawn_downsampled_in_thumbnails_and_contact_sheets(example_scene, tmp_path, monkeypatch):
    import cv2

    from matfuse_usd.preview import sheet
    from matfuse_usd.preview.shading import MAX_TEXTURE, TextureCache
    from matfuse_usd.textures import read_maps
    small = read_maps(EXAMPLES / "materials" / "bricks")
    big = small.replace(**{name: cv2.resize(image, (4096, 4096), interpolation=cv2.INTER_NEAREST)
                           for name, image in small.items()})
    folder = tmp_path / "bricks4k"
    for name, image in big.items():
        write_image(folder / f"{name}.png", image)
    out = import_maps(open_scene(example_scene), folder, "/World/Floor", tmp_path / "out")
    assert read_image(thumbnail_for_output(out, size=64)).shape == (64, 64, 3)
    texture = next((tmp_path / "out" / "textures").glob("*diffuse*"))
    assert TextureCache().read(str(texture)).shape[:2] == (MAX_TEXTURE, MAX_TEXTURE)
    rendered = []
    flat_tile = sheet._flat_tile
    monkeypatch.setattr(sheet, "_flat_tile", lambda maps: rendered.append(maps.resolution) or flat_tile(maps))
    picture = read_image(sheet.contact_sheet(out.root_layer, tmp_path / "sheet.png"))
    assert rendered == [(sheet.RENDER_SIZE, sheet.RENDER_SIZE)] and picture.shape[1] == 6 * sheet.CELL


def test_turntable_and_paged_contact_sheets(example_scene, tmp_path):
    from PIL import Image

    from matfuse_usd.preview.sheet import CELL, LABEL, contact_sheet
    from matfuse_lab.data.procedural import procedural_maps
    from matfuse_usd.preview.thumbnail import write_turntable
    from matfuse_usd.usd.reader import read_requests
    from matfuse_usd.usd.scene import open_scene
    from matfuse_usd.usd.output_folder import write_output
    from matfuse_usd.usd.writer import GeneratedMaterial
    gif = write_turntable(example_scene, tmp_path / "turn.gif", 4, size=64)
    with Image.open(gif) as animation:
        assert animation.n_frames == 4
        frames = []
        for i in range(4):
            animation.seek(i)
            frames.append(np.asarray(animation.convert("RGB"), np.float32))
    assert all(np.abs(frames[0] - f).mean() > 2 for f in frames[1:])  # the views differ
    strip = read_image(write_turntable(example_scene, tmp_path / "turn.png", 3, size=64))
    assert strip.shape == (64, 192, 3)
    stage = open_scene(example_scene)
    requests = read_requests(stage).requests
    output = write_output(stage, tmp_path / "out", [GeneratedMaterial(r, procedural_maps(i, 64)[0]) for i, r
                                                    in enumerate(requests)])
    pages = contact_sheet(output.root_layer, tmp_path / "sheet.png", per_page=2)
    assert len(requests) == 6 and [p.name for p in pages] == ["sheet_001.png", "sheet_002.png", "sheet_003.png"]
    heights = [read_image(p).shape[0] for p in pages]
    assert heights == [(CELL + LABEL) * 2 + 20] * 3


def test_a_point_instancer_renders_each_prototype_where_its_instances_are():
    """Two prototypes (a red and a blue cube) instanced by protoIndices [0, 1, 0]: read as USD gives
    them (numpy indices into Vt arrays once failed with 'unsupported index type')."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    instancer = UsdGeom.PointInstancer.Define(stage, "/World/Rocks")
    for name, colour in (("Red", (0.9, 0.1, 0.1)), ("Blue", (0.1, 0.1, 0.9))):
        cube = UsdGeom.Cube.Define(stage, f"/World/Rocks/Protos/{name}")
        mesh = UsdGeom.Mesh.Define(stage, f"/World/Rocks/Protos/{name}/Mesh")
        mesh.CreatePointsAttr([(-.4, -.4, -.4), (.4, -.4, -.4), (.4, .4, -.4), (-.4, .4, -.4),
                               (-.4, -.4, .4), (.4, -.4, .4), (.4, .4, .4), (-.4, .4, .4)])
        mesh.CreateFaceVertexCountsAttr([4] * 6)
        mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1, 4, 5, 6, 7, 0, 1, 5, 4, 2, 3, 7, 6, 1, 2, 6, 5, 0, 4, 7, 3])
        mesh.CreateDisplayColorAttr([colour])
        cube.GetPrim().SetTypeName("Xform")
        instancer.GetPrototypesRel().AddTarget(cube.GetPath())
    instancer.CreatePositionsAttr([(-1.5, 0, 0), (0, 0, 0), (1.5, 0, 0)])
    instancer.CreateProtoIndicesAttr([0, 1, 0])
    image = render_stage(stage, 128).image
    red = (image[..., 0] > 0.3) & (image[..., 2] < 0.2)
    blue = (image[..., 2] > 0.3) & (image[..., 0] < 0.2)
    assert red.sum() > blue.sum() > 0  # two red instances, one blue
    middle = np.nonzero(blue.any(axis=0))[0].mean()
    red_columns = np.nonzero(red.any(axis=0))[0]
    assert red_columns.min() < middle < red_columns.max()  # the blue one between the red ones
