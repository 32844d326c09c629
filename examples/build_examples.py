"""Rebuilds the example scene and its material folders (the committed files are its output).

    python examples/build_examples.py
"""

from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdShade

from matfuse_usd.maps import MaterialMaps
from matfuse_usd.textures import write_image, write_maps

HERE = Path(__file__).resolve().parent
SIZE = 256


def height_to_normal(height: np.ndarray, strength: float) -> np.ndarray:
    """OpenGL tangent-space normals (encoded) from a wrap-around height field."""
    dx = (np.roll(height, -1, axis=1) - np.roll(height, 1, axis=1)) * 0.5 * strength
    dy = (np.roll(height, 1, axis=0) - np.roll(height, -1, axis=0)) * 0.5 * strength  # rows go down, +Y up
    n = np.stack([-dx, -dy, np.ones_like(height)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n * 0.5 + 0.5


def smooth_noise(rng, size, cells):
    """Tileable value noise: a coarse random grid upsampled with wrap-around cosine interpolation."""
    grid = rng.random((cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int)
    f = (1 - np.cos((t - i0) * np.pi)) / 2
    rows = grid[i0 % cells] * (1 - f)[:, None] + grid[(i0 + 1) % cells] * f[:, None]
    return rows[:, i0 % cells] * (1 - f)[None] + rows[:, (i0 + 1) % cells] * f[None]


def brick_maps(seed: int = 3) -> MaterialMaps:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    rows, cols, mortar = 8, 4, 5
    row = y // (SIZE // rows)
    xs = (x + (row % 2) * (SIZE // cols // 2)) % SIZE
    col = xs // (SIZE // cols)
    in_mortar = ((y % (SIZE // rows)) < mortar) | ((xs % (SIZE // cols)) < mortar)
    tint = rng.uniform(0.75, 1.1, size=(rows, cols))[row, col]
    grain = smooth_noise(rng, SIZE, 32) * 0.5 + smooth_noise(rng, SIZE, 8) * 0.5
    brick = np.array([0.55, 0.23, 0.16]) * (tint * (0.8 + 0.35 * grain))[..., None]
    diffuse = np.where(in_mortar[..., None], np.array([0.62, 0.6, 0.55]) * (0.9 + 0.2 * grain[..., None]), brick)
    height = np.where(in_mortar, 0.0, 1.0) * (0.85 + 0.15 * grain)
    roughness = np.where(in_mortar, 0.95, 0.7 + 0.2 * grain)[..., None]
    specular = np.full((SIZE, SIZE, 3), 0.2) * (1.1 - 0.3 * grain[..., None])
    return MaterialMaps(diffuse=diffuse, normal=height_to_normal(height, 6.0),
                        roughness=roughness, specular=specular)


def stone_maps(seed: int = 5) -> MaterialMaps:
    rng = np.random.default_rng(seed)
    n = smooth_noise(rng, SIZE, 16) * 0.6 + smooth_noise(rng, SIZE, 64) * 0.4
    grey = 0.35 + 0.35 * n
    diffuse = np.stack([grey, grey * 0.97, grey * 0.92], axis=-1)
    return MaterialMaps(diffuse=diffuse, normal=height_to_normal(n, 8.0),
                        roughness=(0.6 + 0.3 * (1 - n))[..., None], specular=np.full((SIZE, SIZE, 3), 0.18))


def sketch_image() -> np.ndarray:
    """White lines on black: a herringbone-like grid of strokes."""
    img = np.zeros((SIZE, SIZE), dtype=np.float32)
    img[::32, :] = 1.0
    for k in range(0, SIZE, 32):
        img[:, k:k + 2] = 1.0 if (k // 32) % 2 == 0 else img[:, k:k + 2]
    return img


def reference_image() -> np.ndarray:
    rng = np.random.default_rng(11)
    n = smooth_noise(rng, SIZE, 12)
    wood = 0.5 + 0.5 * np.sin(np.arange(SIZE)[None, :] / 6.0 + n * 12.0)
    return np.stack([0.45 + 0.25 * wood, 0.28 + 0.15 * wood, 0.12 + 0.08 * wood], axis=-1)


def photo_image() -> np.ndarray:
    """A stand-in for a photo of cobblestones: a procedural material lit by a lamp, lighting baked in."""
    from matfuse_lab.data.procedural import generate
    return generate(21, SIZE, family="cobblestones", renders=1).renders[0]


def add_box(stage, path, size, translate):
    """A cube as a Mesh with faceVarying `st`, so every face shows the whole texture."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    h = np.asarray(size, dtype=float) / 2
    corners = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
    faces = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (2, 3, 7, 6), (1, 2, 6, 5), (0, 4, 7, 3)]
    mesh.CreatePointsAttr([tuple(np.array(c) * h) for c in corners])
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    mesh.CreateExtentAttr([tuple(-h), tuple(h)])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)] * 6)
    UsdGeom.XformCommonAPI(mesh).SetTranslate(translate)
    return mesh


def add_request(prim, **attrs):
    prim.AddAppliedSchema("MatFuseRequestAPI")
    types = {str: Sdf.ValueTypeNames.String, int: Sdf.ValueTypeNames.Int, float: Sdf.ValueTypeNames.Float}
    for name, value in attrs.items():
        prim.CreateAttribute(f"matfuse:{name}", types[type(value)]).Set(value)


def build_scene(path: Path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    Usd.ModelAPI(world).SetKind("component")

    floor = add_box(stage, "/World/Floor", (4.0, 0.1, 4.0), (0, -0.05, 0))
    add_request(floor.GetPrim(), prompt="worn red bricks with grey mortar", seed=7)

    crate = add_box(stage, "/World/Crate", (1.0, 1.0, 1.0), (-1.0, 0.5, 0.0))
    add_request(crate.GetPrim(), prompt="old wooden planks", seed=1)
    crate.GetPrim().CreateAttribute("matfuse:palette", Sdf.ValueTypeNames.Color3fArray).Set(
        [(0.30, 0.12, 0.04), (0.55, 0.33, 0.14), (0.12, 0.05, 0.02)])

    panel = add_box(stage, "/World/Panel", (1.0, 1.0, 0.1), (0.8, 0.5, -0.8))
    add_request(panel.GetPrim(), seed=2)
    panel.GetPrim().CreateAttribute("matfuse:sketch", Sdf.ValueTypeNames.Asset).Set("./requests/sketch.png")
    panel.GetPrim().CreateAttribute("matfuse:palette:hex", Sdf.ValueTypeNames.StringArray).Set(
        ["#3b5b7a", "#c8c2b0"])

    plinth = add_box(stage, "/World/Plinth", (0.6, 0.6, 0.6), (1.0, 0.3, 0.8))
    add_request(plinth.GetPrim(), seed=3)
    plinth.GetPrim().CreateAttribute("matfuse:image", Sdf.ValueTypeNames.Asset).Set("./requests/reference.png")

    # A photo kept as the diffuse map; the other maps are generated around it.
    wall = add_box(stage, "/World/Wall", (1.4, 1.2, 0.1), (0.2, 0.6, -1.8))
    add_request(wall.GetPrim(), seed=5)
    wall.GetPrim().CreateAttribute("matfuse:photo", Sdf.ValueTypeNames.Asset).Set("./requests/photo.png")

    # An existing material from the library, and a request that edits its diffuse map only.
    looks = UsdGeom.Scope.Define(stage, "/World/Looks")
    stone = UsdShade.Material.Define(stage, looks.GetPath().AppendChild("Stone"))
    surface = UsdShade.Shader.Define(stage, stone.GetPath().AppendChild("Surface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    stone.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, stone.GetPath().AppendChild("TexCoords"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    wiring = {"diffuse": ("diffuseColor", Sdf.ValueTypeNames.Color3f, "rgb", "sRGB"),
              "normal": ("normal", Sdf.ValueTypeNames.Normal3f, "rgb", "raw"),
              "roughness": ("roughness", Sdf.ValueTypeNames.Float, "r", "raw"),
              "specular": ("specularColor", Sdf.ValueTypeNames.Color3f, "rgb", "sRGB")}
    for name, (inp, inp_type, out, space) in wiring.items():
        tex = UsdShade.Shader.Define(stage, stone.GetPath().AppendChild(f"{name.title()}Texture"))
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./materials/stone/{name}.png")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
        if name == "normal":
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2, 2, 2, 1))
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1, -1, -1, 0))
        channel = tex.CreateOutput(out, Sdf.ValueTypeNames.Float if out == "r" else Sdf.ValueTypeNames.Float3)
        surface.CreateInput(inp, inp_type).ConnectToSource(channel)

    pillar = add_box(stage, "/World/Pillar", (0.4, 1.6, 0.4), (-1.2, 0.8, -1.2))
    UsdShade.MaterialBindingAPI.Apply(pillar.GetPrim()).Bind(stone)
    add_request(pillar.GetPrim(), prompt="mossy green stone", seed=4)
    pillar.GetPrim().CreateAttribute("matfuse:edit:maps", Sdf.ValueTypeNames.TokenArray).Set(["diffuse"])
    pillar.GetPrim().CreateRelationship("matfuse:edit:source").SetTargets([stone.GetPath()])
    pillar.GetPrim().CreateAttribute("matfuse:edit:mask", Sdf.ValueTypeNames.Asset).Set("./requests/mask.png")
    stage.GetRootLayer().Save()


def main():
    write_maps(brick_maps(), HERE / "materials" / "bricks", "x")
    for p in (HERE / "materials" / "bricks").glob("x_*.png"):
        p.rename(p.with_name(p.name[2:]))
    write_maps(stone_maps(), HERE / "materials" / "stone", "x")
    for p in (HERE / "materials" / "stone").glob("x_*.png"):
        p.rename(p.with_name(p.name[2:]))
    write_image(HERE / "requests" / "sketch.png", sketch_image())
    write_image(HERE / "requests" / "reference.png", reference_image())
    write_image(HERE / "requests" / "photo.png", photo_image())
    mask = np.zeros((SIZE, SIZE), dtype=np.float32)
    mask[SIZE // 2:, :] = 1.0  # regenerate the lower half only
    write_image(HERE / "requests" / "mask.png", mask)
    build_scene(HERE / "scene.usda")


if __name__ == "__main__":
    main()
