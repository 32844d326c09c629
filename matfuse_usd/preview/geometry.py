"""Composed USD stage -> drawable triangle meshes in world space (Y up), with their surfaces.

Meshes and the gprims (Cube, Sphere, Cylinder, Cone, Capsule, tessellated by trimesh).
Payloads loaded, instance proxies and point instancers expanded, `visibility` and `purpose`
honoured (default and render drawn; proxy only where a stage has no render-purpose prim; guide
never). Every primvar interpolation is expanded to face corners, so n-gons, holes, left-handed
winding and GeomSubsets with their own bindings all reduce to one corner-indexed layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdShade

from .shading import Surface, TextureCache


@dataclass
class DrawMesh:
    positions: np.ndarray  # (N, 3) float32, one per face corner, in the mesh's own space
    normals: np.ndarray  # (N, 3)
    uvs: np.ndarray | None  # (N, 2)
    colors: np.ndarray | None  # (N, 3) displayColor when it varies
    triangles: np.ndarray  # (T, 3) corner indices
    surface: Surface
    poses: list[np.ndarray]  # world matrices (4, 4), column-vector convention; several for instancers
    path: str
    material: str = ""  # the bound Material's path ("" for none)


def column_matrix(m: Gf.Matrix4d) -> np.ndarray:
    """USD matrices are row-vector: transpose for column-vector renderers."""
    return np.array(m, dtype=np.float64).T


def z_up_to_y_up() -> np.ndarray:
    r = np.eye(4)
    r[1:3, 1:3] = [[0, 1], [-1, 0]]  # rotate -90 degrees about X: +Z becomes +Y
    return r


def stage_meshes(stage: Usd.Stage, time=Usd.TimeCode.Default()) -> tuple[list[DrawMesh], list[str]]:
    """All drawable meshes and the warnings met on the way."""
    xforms = UsdGeom.XformCache(time)
    cache = TextureCache()
    up = z_up_to_y_up() if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else np.eye(4)
    render_purpose = any(UsdGeom.Imageable(p).ComputePurpose() == UsdGeom.Tokens.render
                         for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Imageable))
    shown = {UsdGeom.Tokens.default_, UsdGeom.Tokens.render} | (set() if render_purpose else {UsdGeom.Tokens.proxy})
    meshes, warnings = [], []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible or img.ComputePurpose() not in shown:
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            meshes += _instanced(UsdGeom.PointInstancer(prim), xforms, cache, time, up, warnings)
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Mesh) or prim.GetTypeName() in _GPRIMS:
            pose = _pose(up @ column_matrix(xforms.GetLocalToWorldTransform(prim)), prim, warnings)
            if pose is not None:
                meshes += _prim_draws(prim, [pose], cache, time, warnings)
    return meshes, warnings


def _pose(matrix: np.ndarray, prim: Usd.Prim, warnings: list[str]) -> np.ndarray | None:
    """A world matrix a renderer can take: finite, affine (a projective bottom row is dropped, with
    a warning); None (the prim left out) when it is not finite."""
    if not np.isfinite(matrix).all():
        warnings.append(f"{prim.GetPath()}: its transform is not finite; not drawn")
        return None
    if not np.allclose(matrix[3], [0, 0, 0, 1]):
        warnings.append(f"{prim.GetPath()}: its transform is projective; drawn with the affine part only")
        matrix = matrix.copy()
        matrix[3] = [0, 0, 0, 1]
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:  # flattens the prim: nothing to see, no normals
        warnings.append(f"{prim.GetPath()}: its transform is singular (scales to nothing); not drawn")
        return None
    return matrix


def _prim_draws(prim: Usd.Prim, poses, cache, time, warnings) -> list[DrawMesh]:
    """A Mesh or a gprim's draws; a prim whose data cannot be drawn is left out with a warning
    naming it, never stopping the picture."""
    try:
        if prim.IsA(UsdGeom.Mesh):
            return _mesh_draws(UsdGeom.Mesh(prim), poses, cache, time, warnings)
        return _gprim_draws(prim, poses, cache, time, warnings)
    except (ValueError, TypeError, IndexError, np.linalg.LinAlgError) as err:
        warnings.append(f"{prim.GetPath()}: cannot be drawn ({type(err).__name__}: {err}); left out")
        return []


def _instanced(instancer: UsdGeom.PointInstancer, xforms, cache, time, up, warnings) -> list[DrawMesh]:
    transforms = instancer.ComputeInstanceTransformsAtTime(time, time)
    proto_index = np.asarray(instancer.GetProtoIndicesAttr().Get(time) or [], np.int64)
    prototypes = instancer.GetPrototypesRel().GetForwardedTargets()
    world = column_matrix(xforms.GetLocalToWorldTransform(instancer.GetPrim()))
    stage = instancer.GetPrim().GetStage()
    draws = []
    for p, proto_path in enumerate(prototypes):
        instances = [up @ world @ column_matrix(transforms[int(i)]) for i in np.nonzero(proto_index == p)[0]]  # Vt takes no numpy ints
        if not instances:
            continue
        root = stage.GetPrimAtPath(proto_path)
        for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            drawable = prim.IsA(UsdGeom.Mesh) or prim.GetTypeName() in _GPRIMS
            if drawable and UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible:
                local = column_matrix(xforms.ComputeRelativeTransform(prim, root)[0]) if prim != root else np.eye(4)
                poses = [_pose(pose @ local, prim, warnings) for pose in instances]
                draws += _prim_draws(prim, [q for q in poses if q is not None], cache, time, warnings)
    return draws


def _array(value, dtype, width: int | None = None) -> np.ndarray | None:
    """An attribute's value as a (N,) or (N, width) array; None when it is not an array of that shape
    (a scalar, or points authored with the wrong type)."""
    if value is None or isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        return None
    try:
        data = np.asarray(value, dtype)
    except (TypeError, ValueError):
        return None
    if data.ndim != (1 if width is None else 2) or (width is not None and data.shape[1] != width):
        return None
    return data


def _mesh_draws(mesh: UsdGeom.Mesh, poses, cache: TextureCache, time, warnings) -> list[DrawMesh]:
    counts = _array(mesh.GetFaceVertexCountsAttr().Get(time), np.int64)
    indices = _array(mesh.GetFaceVertexIndicesAttr().Get(time), np.int64)
    points = _array(mesh.GetPointsAttr().Get(time), np.float32, 3)
    if counts is None or indices is None or points is None or not len(counts) or not len(points) \
            or counts.sum() != len(indices) or (counts < 0).any():
        return []
    if indices.min() < 0 or indices.max() >= len(points):
        warnings.append(f"{mesh.GetPath()}: a face index is outside its {len(points)} points; not drawn")
        return []
    if not np.isfinite(points).all():
        warnings.append(f"{mesh.GetPath()}: its points are not all finite; not drawn")
        return []
    left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
    face_of_corner = np.repeat(np.arange(len(counts)), counts)
    tris, tri_face = _triangulate(counts, left)
    holes = np.asarray(mesh.GetHoleIndicesAttr().Get(time) or [], np.int64)
    if len(holes):
        keep = ~np.isin(tri_face, holes)
        tris, tri_face = tris[keep], tri_face[keep]
    positions = points[indices]
    normals = _normals(mesh, points, indices, counts, face_of_corner, tris, time)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    colors = _corner_primvar(primvars.GetPrimvar("displayColor"), indices, counts, time)
    constant_colour = None
    if colors is not None and np.allclose(colors, colors[:1]):
        constant_colour, colors = colors[0], None

    binding = UsdShade.MaterialBindingAPI(mesh.GetPrim())
    groups = []  # (surface, triangle mask, material path)
    covered = np.zeros(len(tris), bool)
    for subset in binding.GetMaterialBindSubsets():
        faces = np.asarray(subset.GetIndicesAttr().Get(time) or [], np.int64)
        mask = np.isin(tri_face, faces) & ~covered
        covered |= mask
        material = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
        groups.append((cache.surface(material, constant_colour), mask, str(material.GetPath()) if material else ""))
    if not covered.all():
        material = binding.ComputeBoundMaterial()[0]
        groups.append((cache.surface(material, constant_colour), ~covered, str(material.GetPath()) if material else ""))

    draws = []
    for surface, mask, material_path in groups:
        if not mask.any():
            continue
        warnings += [w for w in surface.warnings if w not in warnings]
        uvs = _corner_primvar(primvars.GetPrimvar(surface.varname), indices, counts, time)
        if uvs is None and surface.varname != "st":
            uvs = _corner_primvar(primvars.GetPrimvar("st"), indices, counts, time)
        if uvs is not None:
            uvs = uvs[:, :2]
            if surface.st_transform is not None:
                h = np.concatenate([uvs, np.ones((len(uvs), 1), np.float32)], axis=1) @ surface.st_transform.T
                uvs = h[:, :2].astype(np.float32)
        draws.append(DrawMesh(positions, normals, uvs, colors, tris[mask], surface, poses, str(mesh.GetPath()),
                              material_path))
    return draws


# Gprims as trimesh tessellates them, in USD's conventions (centred, along `axis`, default Z).
_GPRIMS = ("Cube", "Sphere", "Cylinder", "Cone", "Capsule")
_AXIS_FROM_Z = {"X": np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], np.float64),
                "Y": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64), "Z": np.eye(3)}


def _gprim_draws(prim: Usd.Prim, poses, cache: TextureCache, time, warnings) -> list[DrawMesh]:
    import trimesh  # its shape builders: only for USD's implicit shapes (Cube, Sphere, ...)

    kind = prim.GetTypeName()
    get = lambda name, default: _finite(prim.GetAttribute(name).Get(time), default)  # noqa: E731
    if kind == "Cube":
        shape, smooth = trimesh.creation.box(extents=[get("size", 2.0)] * 3), False
    elif kind == "Sphere":
        shape, smooth = trimesh.creation.icosphere(subdivisions=3, radius=get("radius", 1.0)), True
    else:
        radius, height = get("radius", 1.0 if kind != "Capsule" else 0.5), get("height", 2.0 if kind != "Capsule" else 1.0)
        if kind == "Cylinder":
            shape = trimesh.creation.cylinder(radius=radius, height=height, sections=48)
        elif kind == "Cone":  # trimesh's base sits at z = 0; USD's cone is centred
            shape = trimesh.creation.cone(radius=radius, height=height, sections=48)
            shape.apply_translation([0, 0, -height / 2])
        else:
            shape = trimesh.creation.capsule(height=height, radius=radius, count=[24, 24])
        shape.vertices = shape.vertices @ _AXIS_FROM_Z.get(str(prim.GetAttribute("axis").Get(time)), np.eye(3)).T
        shape, smooth = shape.smooth_shaded, True  # split at the caps' rims: smooth sides, flat caps
    faces = np.asarray(shape.faces, np.int64)
    positions = np.asarray(shape.vertices, np.float32)[faces].reshape(-1, 3)
    if smooth:
        normals = np.asarray(shape.vertex_normals, np.float32)[faces].reshape(-1, 3)
    else:
        normals = np.repeat(np.asarray(shape.face_normals, np.float32), 3, axis=0)
    colour = _array(UsdGeom.Gprim(prim).GetDisplayColorAttr().Get(time), np.float32, 3)
    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    surface = cache.surface(material, colour[0] if colour is not None and len(colour) else None)
    warnings += [w for w in surface.warnings if w not in warnings]
    triangles = np.arange(len(positions), dtype=np.int64).reshape(-1, 3)
    return [DrawMesh(positions, normals, None, None, triangles, surface, poses, str(prim.GetPath()),
                     str(material.GetPath()) if material else "")]


def _finite(value, default: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return default
    return value if np.isfinite(value) and value > 0 else default


def _triangulate(counts: np.ndarray, left_handed: bool):
    """Fan triangulation over face corners -> ((T, 3) corner indices, (T,) face index)."""
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fans = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), fans)
    k = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans) + 1
    base = offsets[face]
    a, b, c = base, base + k, base + k + 1
    tris = np.stack([a, c, b] if left_handed else [a, b, c], axis=1)
    return tris, face


def _corner_primvar(primvar, indices, counts, time):
    """Any interpolation, expanded to one value per face corner: (N, C) float32."""
    if not primvar or not primvar.HasValue():
        return None
    value = primvar.ComputeFlattened(time)
    if value is None or len(value) == 0:
        return None
    data = np.asarray(value, np.float32).reshape(len(value), -1)
    interp = primvar.GetInterpolation()
    if interp == UsdGeom.Tokens.constant:
        return np.repeat(data[:1], len(indices), axis=0)
    if interp == UsdGeom.Tokens.uniform:
        return data[np.repeat(np.arange(len(counts)), counts)] if len(data) >= len(counts) else None
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return data[indices] if len(data) > indices.max() else None
    if interp == UsdGeom.Tokens.faceVarying:
        return data if len(data) == len(indices) else None
    return None


def _normals(mesh, points, indices, counts, face_of_corner, tris, time):
    primvars = UsdGeom.PrimvarsAPI(mesh)
    authored = _corner_primvar(primvars.GetPrimvar("normals"), indices, counts, time)
    data = _array(mesh.GetNormalsAttr().Get(time), np.float32, 3) if mesh.GetNormalsAttr().HasValue() else None
    if authored is None and data is not None:
        interp = mesh.GetNormalsInterpolation()
        if interp == UsdGeom.Tokens.faceVarying and len(data) == len(indices):
            authored = data
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(data) == len(points):
            authored = data[indices]
        elif interp == UsdGeom.Tokens.uniform and len(data) == len(counts):
            authored = data[face_of_corner]
    if authored is not None:
        return _unit(authored)
    corner_pos = points[indices]
    tri_normal = np.cross(corner_pos[tris[:, 1]] - corner_pos[tris[:, 0]], corner_pos[tris[:, 2]] - corner_pos[tris[:, 0]])
    face_normal = np.zeros((len(counts), 3), np.float32)
    np.add.at(face_normal, face_of_corner[tris[:, 0]], tri_normal)
    if mesh.GetSubdivisionSchemeAttr().Get(time) == UsdGeom.Tokens.none:  # polygonal: faceted
        return _unit(face_normal[face_of_corner])
    point_normal = np.zeros((len(points), 3), np.float32)  # smooth: area-weighted per point
    np.add.at(point_normal, indices, face_normal[face_of_corner])
    return _unit(point_normal[indices])


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return (v / np.where(n > 1e-12, n, 1.0)).astype(np.float32)


MAX_TRIANGLES = 4_000_000  # drawn per thumbnail; beyond it the smallest meshes are left out


def merge_static(meshes: list[DrawMesh], max_triangles: int = MAX_TRIANGLES) -> tuple[list[DrawMesh], list[str]]:
    """Fewer, larger draws: every single-pose mesh is moved to world space and merged with the others
    of the same Surface (one GPU buffer and one set of textures per material, not per mesh);
    instanced meshes stay instanced. When the scene holds more than `max_triangles` (instances
    counted), the smallest meshes are left out and a warning says how many."""
    warnings = []
    total = sum(len(m.triangles) * len(m.poses) for m in meshes)
    if total > max_triangles:
        by_size = sorted(meshes, key=_world_size, reverse=True)
        kept, drawn = [], 0
        for mesh in by_size:
            cost = len(mesh.triangles) * len(mesh.poses)
            if drawn + cost <= max_triangles:
                kept.append(mesh)
                drawn += cost
        warnings.append(f"{total:,} triangles exceed the thumbnail's {max_triangles:,}: the "
                        f"{len(meshes) - len(kept):,} smallest of {len(meshes):,} meshes are not drawn")
        meshes = kept
    groups: dict[tuple, list[DrawMesh]] = {}
    out = []
    for mesh in meshes:
        if len(mesh.poses) != 1:
            out.append(mesh)
            continue
        key = (id(mesh.surface), mesh.uvs is None, mesh.colors is None)
        groups.setdefault(key, []).append(mesh)
    for group in groups.values():
        out.append(group[0] if len(group) == 1 else _merged(group))
    return out, warnings


def _merged(group: list[DrawMesh]) -> DrawMesh:
    positions, normals, uvs, colors, triangles = [], [], [], [], []
    offset = 0
    for mesh in group:
        used = np.unique(mesh.triangles)
        remap = np.full(len(mesh.positions), -1, np.int64)
        remap[used] = np.arange(len(used)) + offset
        pose = mesh.poses[0]
        positions.append(mesh.positions[used] @ pose[:3, :3].T.astype(np.float32) + pose[:3, 3].astype(np.float32))
        normal_matrix = np.linalg.inv(pose[:3, :3]).T.astype(np.float32)  # normals: inverse transpose
        normals.append(_unit(mesh.normals[used] @ normal_matrix.T))
        if mesh.uvs is not None:
            uvs.append(mesh.uvs[used])
        if mesh.colors is not None:
            colors.append(mesh.colors[used])
        triangles.append(remap[mesh.triangles])
        offset += len(used)
    first = group[0]
    return DrawMesh(np.concatenate(positions), np.concatenate(normals), np.concatenate(uvs) if uvs else None,
                    np.concatenate(colors) if colors else None, np.concatenate(triangles), first.surface,
                    [np.eye(4)], f"{first.path} (+{len(group) - 1} merged)", first.material)


def _world_size(mesh: DrawMesh) -> float:
    p = mesh.positions[np.unique(mesh.triangles)]
    if not len(p):
        return 0.0
    scale = max(float(np.abs(np.linalg.det(pose[:3, :3]))) ** (1 / 3) for pose in mesh.poses)
    return float(np.linalg.norm(p.max(0) - p.min(0))) * scale
