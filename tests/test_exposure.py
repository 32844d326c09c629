"""Thumbnail exposure, tone mapping and lights as authored, on a scene built like the usd-wg
`NormalsTextureBiasAndScale` conformance asset (that asset is not among the shared fixtures): a
grey, rough cube with a normal map, a DistantLight of unauthored intensity, three invisible ones."""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from matfuse_usd.preview.exposure import aces_filmic
from matfuse_usd.preview.lights import blackbody_rgb
from matfuse_usd.preview.thumbnail import BACKGROUND, render_stage
from matfuse_usd.textures import write_image

SIZE = 128
# The cube's faces: corners in order, their normal.
FACES = [([0, 1, 3, 2], (-1, 0, 0)), ([4, 6, 7, 5], (1, 0, 0)), ([0, 4, 5, 1], (0, -1, 0)),
         ([2, 3, 7, 6], (0, 1, 0)), ([0, 2, 6, 4], (0, 0, -1)), ([1, 5, 7, 3], (0, 0, 1))]


def _normal_map(path, size=128):
    """An embossed ring, tangent-space normals encoded n * 0.5 + 0.5."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size - 0.5
    height = np.clip(1 - np.abs(np.hypot(x, y) - 0.3) / 0.08, 0, 1)
    dy, dx = np.gradient(height * 12)
    n = np.stack([-dx, dy, np.ones_like(dx)], axis=-1)
    write_image(path, n / np.linalg.norm(n, axis=-1, keepdims=True) * 0.5 + 0.5)


def cube_scene(folder, *, normal_map=True, white=False, lights=("angled", "invisible"), intensity=None,
               dome=None, temperature=None):
    folder.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(folder / "cube.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdGeom.Xform.Define(stage, "/Cube")
    stage.SetDefaultPrim(root.GetPrim())
    corners = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    mesh = UsdGeom.Mesh.Define(stage, "/Cube/Mesh")
    points, normals, st = [], [], []
    for quad, normal in FACES:
        points += [Gf.Vec3f(*(np.array(corners[i], float) * 10)) for i in quad]
        normals += [Gf.Vec3f(*normal)] * 4
        st += [Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1), Gf.Vec2f(0, 1)]
    mesh.CreatePointsAttr(points)
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr(list(range(24)))
    mesh.CreateNormalsAttr(normals)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                            UsdGeom.Tokens.faceVarying).Set(st)
    material = UsdShade.Material.Define(stage, "/Looks/Grey")
    surface = UsdShade.Shader.Define(stage, "/Looks/Grey/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((1, 1, 1) if white else (0.486, 0.486, 0.486))
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    if normal_map:
        _normal_map(folder / "normal.png")
        reader = UsdShade.Shader.Define(stage, "/Looks/Grey/St")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        texture = UsdShade.Shader.Define(stage, "/Looks/Grey/Normal")
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./normal.png")
        texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2, 2, 2, 2))
        texture.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1, -1, -1, -1))
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(texture.ConnectableAPI(), "rgb")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    camera = UsdGeom.Camera.Define(stage, "/Camera")  # the conformance asset's view
    camera.CreateFocalLengthAttr(100.0)
    camera.CreateHorizontalApertureAttr(20.955)
    camera.CreateVerticalApertureAttr(20.955)
    camera.CreateClippingRangeAttr(Gf.Vec2f(1, 10000))
    UsdGeom.XformCommonAPI(camera).SetTranslate((-135, 145, -135))
    UsdGeom.XformCommonAPI(camera).SetRotate((-35, -135, 0), UsdGeom.XformCommonAPI.RotationOrderZXY)
    if "angled" in lights:
        light = UsdLux.DistantLight.Define(stage, "/Cube/AngledLight")
        UsdGeom.XformCommonAPI(light).SetRotate((235, 60, 0), UsdGeom.XformCommonAPI.RotationOrderZXY)
        if intensity is not None:
            light.CreateIntensityAttr(intensity)
        if temperature is not None:
            light.CreateEnableColorTemperatureAttr(True)
            light.CreateColorTemperatureAttr(temperature)
    if "invisible" in lights:
        for name, rotate in (("FromRight", (0, 270, 0)), ("FromLeft", (0, 180, 0)), ("FromAbove", (270, 0, 0))):
            light = UsdLux.DistantLight.Define(stage, f"/Cube/{name}")
            UsdGeom.XformCommonAPI(light).SetRotate(rotate, UsdGeom.XformCommonAPI.RotationOrderZXY)
            light.CreateIntensityAttr(500.0)
            UsdGeom.Imageable(light).MakeInvisible()
    if dome is not None:
        UsdLux.DomeLight.Define(stage, "/Dome").CreateColorAttr(dome)
    stage.Save()
    return stage


def _cube_mask(frame):
    return np.abs(frame.image - np.asarray(BACKGROUND, np.float32)).max(axis=2) > 2 / 255


def _face_brightness(frame):
    """Median luminance around the centre of each face the camera sees (a face whose centre
    projects inside the frame and lies towards the camera)."""
    eye = frame.camera_pose[:3, 3]
    out = {}
    for quad, normal in FACES:
        corners = np.array([(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)[quad] * 10
        centre = corners.mean(0)
        if np.dot(eye - centre, normal) <= 0:
            continue
        px, py = np.round(frame.project(centre[None])[0]).astype(int)
        window = frame.image[py - 3:py + 4, px - 3:px + 4]
        out[normal] = float(np.median(window @ [0.2126, 0.7152, 0.0722]))
    return out


def test_faces_differ_and_almost_nothing_clips(tmp_path):
    frame = render_stage(cube_scene(tmp_path / "a"), SIZE, camera="/Camera")
    faces = _face_brightness(frame)
    assert len(faces) == 3
    values = sorted(faces.values())
    assert min(np.diff(values)) > 0.03, faces  # three distinct face brightnesses
    cube = _cube_mask(frame)
    clipped = (frame.image >= 254.5 / 255).any(axis=2) & cube
    assert clipped.sum() <= 0.01 * cube.sum()


def test_a_white_cube_under_the_default_rig_is_not_clipped(tmp_path):
    frame = render_stage(cube_scene(tmp_path / "w", white=True, normal_map=False, lights=()), SIZE)
    cube = _cube_mask(frame)
    assert ((frame.image >= 254.5 / 255).any(axis=2) & cube).sum() <= 0.01 * cube.sum()
    assert np.ptp(list(_face_brightness(frame).values())) > 0.05


def test_the_normal_map_changes_the_picture(tmp_path):
    with_map = render_stage(cube_scene(tmp_path / "n"), SIZE, camera="/Camera")
    without = render_stage(cube_scene(tmp_path / "f", normal_map=False), SIZE, camera="/Camera",
                           exposure=with_map.exposure)
    cube = _cube_mask(with_map) & _cube_mask(without)
    assert np.abs(with_map.image - without.image)[cube].mean() > 0.01


def test_lights_follow_usd(tmp_path):
    metered = render_stage(cube_scene(tmp_path / "base"), SIZE)
    ev = metered.exposure
    base = render_stage(cube_scene(tmp_path / "base"), SIZE, exposure=ev)
    np.testing.assert_array_equal(base.image, metered.image)
    # Invisible lights add nothing.
    only_visible = render_stage(cube_scene(tmp_path / "vis", lights=("angled",)), SIZE, exposure=ev)
    np.testing.assert_array_equal(base.image, only_visible.image)
    # An unauthored intensity is USD's default (50,000 for a DistantLight); twice it is +1 EV before
    # the tone curve.
    double = render_stage(cube_scene(tmp_path / "x2", intensity=100000.0), SIZE, exposure=ev)
    lit = base.linear.sum(axis=2) > 0.01
    ratio = double.linear[lit].sum() / base.linear[lit].sum()
    assert abs(ratio - 2) < 0.05, ratio
    # Metered, the two look alike: the exposure takes care of the level.
    assert abs(ev - render_stage(cube_scene(tmp_path / "m2", intensity=100000.0), SIZE).exposure - 1) < 0.1
    # A warm colour temperature warms the picture.
    warm = render_stage(cube_scene(tmp_path / "k", temperature=3000.0), SIZE, exposure=ev)
    r, b = warm.linear[lit][:, 0].sum(), warm.linear[lit][:, 2].sum()
    assert r > 1.5 * b


def test_a_dome_light_alone_lights_the_scene(tmp_path):
    frame = render_stage(cube_scene(tmp_path / "d", lights=(), dome=(0.8, 0.9, 1.0)), SIZE)
    cube = _cube_mask(frame)
    assert cube.mean() > 0.05 and frame.linear[cube].mean() > 0.05
    assert frame.linear[cube][:, 2].mean() > frame.linear[cube][:, 0].mean()  # its colour


def test_tone_curve_and_black_body():
    x = np.array([0.0, 0.18, 1.0, 4.0, 16.0])
    y = aces_filmic(x)
    assert y[0] == 0 and np.all(np.diff(y) > 0) and y[-1] < 1.0 + 1e-6 and abs(y[1] - 0.267) < 0.01
    warm, daylight, cool = blackbody_rgb(2700), blackbody_rgb(6500), blackbody_rgb(12000)
    assert warm[0] > warm[2] and cool[2] > cool[0]
    assert np.allclose(daylight, 1, atol=0.1)  # 6500 K is near sRGB's white point


@pytest.mark.parametrize("ev", [-1.0, 1.0])
def test_exposure_override(tmp_path, ev):
    stage = cube_scene(tmp_path / "e")
    a = render_stage(stage, SIZE)
    b = render_stage(stage, SIZE, exposure=a.exposure + ev)
    lit = a.linear.sum(axis=2) > 0.01
    assert abs(b.linear[lit].sum() / a.linear[lit].sum() - 2 ** ev) < 0.05 * 2 ** ev


def _quad_material(stage, path, folder, **textures):
    """A UsdPreviewSurface on `st` with the given inputs as textures: name -> (pixels, output, transform)."""
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.5, 0.5, 0.5))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, f"{path}/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    for name, (pixels, output, scale) in textures.items():
        write_image(folder / f"{name}.png", pixels)
        texture = UsdShade.Shader.Define(stage, f"{path}/{name}")
        texture.CreateIdAttr("UsdUVTexture")
        texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{name}.png")
        st_source = reader
        if scale is not None:
            transform = UsdShade.Shader.Define(stage, f"{path}/{name}Transform")
            transform.CreateIdAttr("UsdTransform2d")
            transform.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
            transform.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(scale)
            st_source = transform
        texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source.ConnectableAPI(), "result")
        kind = Sdf.ValueTypeNames.Float if output in "rgba" else Sdf.ValueTypeNames.Color3f
        surface.CreateInput(name, kind).ConnectToSource(texture.ConnectableAPI(), output)
    return material, surface


def _quad_stage(folder):
    folder.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(folder / "quad.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    mesh = UsdGeom.Mesh.Define(stage, "/Quad")
    mesh.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        [(0, 0), (1, 0), (1, 1), (0, 1)])
    camera = UsdGeom.Camera.Define(stage, "/Camera")
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(36.0)
    UsdGeom.XformCommonAPI(camera).SetTranslate((0, 0, 2.2))
    return stage, mesh


def test_opacity_cut_out_and_emissive_textures_show(tmp_path):
    left_half = np.zeros((32, 32, 1), np.float32)
    left_half[:, :16] = 1
    stage, mesh = _quad_stage(tmp_path / "o")
    material, surface = _quad_material(stage, "/Looks/Cut", tmp_path / "o", opacity=(left_half, "r", None))
    surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    UsdLux.DomeLight.Define(stage, "/Dome")
    stage.Save()
    frame = render_stage(stage, SIZE, camera="/Camera")
    cube = _cube_mask(frame)
    left, right = cube[:, :SIZE // 2].mean(), cube[:, SIZE // 2:].mean()
    assert left > 0.5 and right < 0.05, (left, right)  # the cut-out half shows the background

    glow = np.zeros((32, 32, 3), np.float32)
    glow[8:24, 8:24] = (1.0, 0.4, 0.1)
    stage, mesh = _quad_stage(tmp_path / "e")
    material, surface = _quad_material(stage, "/Looks/Glow", tmp_path / "e", emissiveColor=(glow, "rgb", None))
    surface.GetInput("diffuseColor").Set((0.02, 0.02, 0.02))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    light = UsdLux.DistantLight.Define(stage, "/Key")
    light.CreateIntensityAttr(1.0)
    stage.Save()
    frame = render_stage(stage, SIZE, camera="/Camera")
    centre, corner = frame.image[SIZE // 2, SIZE // 2], frame.image[6, 6]
    assert centre[0] > corner[0] + 0.3 and centre[0] > centre[2]  # the emissive square glows orange


def test_each_texture_keeps_its_own_st_transform(tmp_path):
    from matfuse_usd.preview.shading import Texture, TextureCache, surface_for
    stripes = np.zeros((32, 32, 3), np.float32)
    stripes[:, :16] = 1  # left half white
    stage, mesh = _quad_stage(tmp_path / "t")
    material, _ = _quad_material(stage, "/Looks/Two", tmp_path / "t", diffuseColor=(stripes, "rgb", None),
                                 roughness=(stripes[..., :1], "r", (2.0, 1.0)))
    surface = surface_for(material, TextureCache())
    assert surface.st_transform is None  # the first texture's (none) sets the mesh's coordinates
    assert isinstance(surface.roughness, Texture)
    rough = surface.roughness.texels[..., 0]
    # Scaled twice along s, the roughness stripes repeat twice across the quad: white, black, white, black.
    columns = rough.mean(axis=0)
    assert columns[2] > 0.9 and columns[12] < 0.1 and columns[18] > 0.9 and columns[28] < 0.1, np.round(columns, 2)


def test_displacement_is_reported_not_drawn(tmp_path):
    from matfuse_usd.preview.shading import TextureCache, surface_for
    stage, mesh = _quad_stage(tmp_path / "d")
    material, surface = _quad_material(stage, "/Looks/Disp", tmp_path / "d")
    material.CreateDisplacementOutput().ConnectToSource(surface.ConnectableAPI(), "displacement")
    assert any("displacement is not drawn" in w for w in surface_for(material, TextureCache()).warnings)
