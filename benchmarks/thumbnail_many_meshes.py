"""Thumbnail time and peak memory of a scene of N small meshes sharing one textured material.

    python benchmarks/thumbnail_many_meshes.py [--meshes 10000] [--runs 3]

Each run is a fresh `matfuse-usd thumbnail` process (stage opening and GL start-up included);
prints the median wall time and the median peak RSS (the target: 10,000 meshes <= 60 s, <= 2 GB).
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdShade

REPO = Path(__file__).resolve().parents[1]
BRICKS = REPO / "examples" / "materials" / "bricks" / "diffuse.png"


def build_scene(path: Path, count: int) -> None:
    """A grid of `count` cubes (12 triangles each, with st), all bound to one textured material."""
    stage = Usd.Stage.CreateNew(str(path))
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    material = UsdShade.Material.Define(stage, "/World/Looks/Bricks")
    surface = UsdShade.Shader.Define(stage, "/World/Looks/Bricks/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    texture = UsdShade.Shader.Define(stage, "/World/Looks/Bricks/Diffuse")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(BRICKS))
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float32) * 0.8
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    side = int(np.ceil(np.sqrt(count)))
    for i in range(count):
        mesh = UsdGeom.Mesh.Define(stage, f"/World/Cubes/C{i}")
        mesh.CreatePointsAttr(corners + np.array([i % side, 0, i // side], np.float32))
        mesh.CreateFaceVertexCountsAttr([4] * 6)
        mesh.CreateFaceVertexIndicesAttr([v for f in faces for v in f])
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.faceVarying)
        st.Set([(0, 0), (1, 0), (1, 1), (0, 1)] * 6)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--meshes", type=int, default=10000)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "many.usdc"
        build_scene(scene, args.meshes)
        times, peaks = [], []
        for _ in range(args.runs):
            start = time.perf_counter()
            run = subprocess.run([sys.executable, "-c", _CHILD, str(scene), str(Path(tmp) / "t.png")],
                                 capture_output=True, text=True)
            times.append(time.perf_counter() - start)
            if run.returncode:
                sys.exit(f"thumbnail failed: {run.stderr[-800:]}")
            peaks.append(float(run.stdout.split()[-1]))
    print(f"{args.meshes} meshes, 512^2 thumbnail: median {statistics.median(times):.1f} s "
          f"(min {min(times):.1f}, max {max(times):.1f}), median peak RSS {statistics.median(peaks) / 1024:.2f} GB "
          f"over {args.runs} runs (target <= 60 s, <= 2 GB)")


_CHILD = """
import resource, sys
from matfuse_usd.preview.thumbnail import write_thumbnail
write_thumbnail(sys.argv[1], sys.argv[2], 512)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""

if __name__ == "__main__":
    main()
