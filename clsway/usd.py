"""The animated forest as a USD geometry cache (usd-core), for Houdini, Blender, Maya and others.

Layout, for ``-o forest.usd``::

    forest.usd                    the stage's metadata and the clips' (template, manifest) on
                                  /forest, over its one sublayer:
    forest.clips/topology.usdc    per tree: bark and leaves meshes (faces, rest points as
                                  primvars:rest and as the points' default, tree id, UVs); the
                                  camera; the wind paths
    forest.clips/manifest.usda    which attributes the clips animate
    forest.clips/frame.0001.usdc  one value clip per frame: points, extent, velocities, wind matte

The topology is a sublayer because a default authored in the layer that holds the clip metadata
would be stronger than the clips (the rest pose would hide them); one layer weaker, it shows only
where no clip has a value.

The top layer and the manifest depend only on the scene, the cache's topology and the options,
so frame ranges exported on different machines write the same ones and stitch into one cache
(the template clip covers the scene's whole frame range; a frame not exported yet shows the
nearest exported one before it: USD holds a clip's last value). Every file is written whole or not at all. ``pxr`` is imported inside
the functions that use it, here and in usd_curves.py (wind paths drawn as USD curves): its only
two users.

Conventions: metersPerUnit 1, Y up (the scene's), time code = frame number, timeCodesPerSecond =
framesPerSecond = the scene's fps; ``velocities`` in m/s at the same time samples as ``points``
(central differences over the neighbour frames in the cache, one-sided at its ends).
"""
from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .atomic import atomic_output
from .cache import Cache
from .camera import CameraPose, framing_points, pose_at
from .errors import CacheError, UsdError
from .frames import Progress
from .names import tree_name
from .path import WindPath
from .plan import forest_plan
from .scene import Scene, load_scene
from .topology import bark_uv, vertex_wind

LEAVES = ("simulated", "rendered")
# Densely sampled wind paths (USD's catmullRom is uniform, ours centripetal): a point every this many metres.
PATH_SAMPLE_SPACING = 0.25
# A clip's bytes per vertex without velocities: points (12) and the wind matte (4).
BYTES_PER_VERTEX = 16



def _define_wind_path(stage, prim_path: str, spec) -> None:
    """A wind's spline as a linear BasisCurves, sampled every PATH_SAMPLE_SPACING m, as wide as
    its particles."""
    from pxr import UsdGeom, Vt
    wind = WindPath(np.asarray(spec.points, np.float64), spec.kind)
    n = max(int(math.ceil(wind.length / PATH_SAMPLE_SPACING)), 1)
    points = wind.position(np.linspace(0.0, wind.length, n + 1)).astype(np.float32)
    curve = UsdGeom.BasisCurves.Define(stage, prim_path)
    curve.CreateTypeAttr(UsdGeom.Tokens.linear)
    curve.CreateCurveVertexCountsAttr(Vt.IntArray([len(points)]))
    curve.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    curve.CreateWidthsAttr(Vt.FloatArray([2.0 * spec.radius]))
    curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curve.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(points)))

@dataclass
class UsdStats:
    frames: list = field(default_factory=list)
    top_bytes: int = 0
    clip_bytes: list = field(default_factory=list)   # per frame written
    seconds: list = field(default_factory=list)      # per frame written
    vertices: int = 0


@dataclass
class _Part:
    """One mesh kind (bark or leaves) split per tree: for tree t, vertices index[start[t]:start[t+1]]
    of the exported vertex array, and its triangles in those local indices."""
    index: np.ndarray        # (N,) int64 exported vertex -> source vertex, grouped by tree
    start: np.ndarray        # (T+1,) int64
    triangles: list          # per tree (n,3) int32, local


def _split(vertex_tree: np.ndarray, triangles: np.ndarray, trees: int) -> _Part:
    order = np.argsort(vertex_tree, kind="stable")
    start = np.searchsorted(vertex_tree[order], np.arange(trees + 1))
    local = np.empty(len(order), np.int64)
    local[order] = np.arange(len(order)) - start[vertex_tree[order]]
    tri_tree = vertex_tree[triangles[:, 0]] if len(triangles) else np.zeros(0, np.int64)
    if len(triangles) and np.any(vertex_tree[triangles] != tri_tree[:, None]):
        raise CacheError("a triangle joins vertices of two trees: the cache's topology is damaged")
    tri_order = np.argsort(tri_tree, kind="stable")
    tri_start = np.searchsorted(tri_tree[tri_order], np.arange(trees + 1))
    tris = [local[triangles[tri_order[tri_start[t]:tri_start[t + 1]]]].astype(np.int32) for t in range(trees)]
    return _Part(order.astype(np.int64), start.astype(np.int64), tris)


def _leaf_uv(rest: np.ndarray, leaf: np.ndarray, petiole: np.ndarray) -> np.ndarray:
    """(N,2) UVs of the leaf vertices: v from the petiole (0) to the tip (1), u across (0..1, 0.5 on
    the midrib), in each leaf's own rest frame."""
    leaves = int(leaf.max()) + 1 if len(leaf) else 0
    w = petiole.astype(np.float64)
    count = np.maximum(np.bincount(leaf, w, leaves), 1)
    anchor = np.stack([np.bincount(leaf, rest[:, k] * w, leaves) for k in range(3)], 1) / count[:, None]
    r = rest - anchor[leaf]
    d = np.linalg.norm(r, axis=1)
    tip = np.zeros((leaves, 3))
    far = np.zeros(leaves)
    np.maximum.at(far, leaf, d)
    is_tip = d >= far[leaf] - 1e-12
    tip[leaf[is_tip]] = r[is_tip]
    axis = tip / np.maximum(np.linalg.norm(tip, axis=1, keepdims=True), 1e-12)
    along = (r * axis[leaf]).sum(1)
    across_vec = r - along[:, None] * axis[leaf]
    across = np.linalg.norm(across_vec, axis=1)
    # the side: the sign against the leaf's first off-axis direction
    ref = np.zeros((leaves, 3))
    order = np.argsort(-across, kind="stable")
    first = np.unique(leaf[order], return_index=True)[1]
    ref[leaf[order[first]]] = across_vec[order[first]]
    side = np.sign((across_vec * ref[leaf]).sum(1))
    length = np.maximum(far, 1e-12)[leaf]
    half_width = np.zeros(leaves)
    np.maximum.at(half_width, leaf, across)
    u = 0.5 + 0.5 * side * across / np.maximum(half_width[leaf], 1e-12)
    v = np.clip(along / length, 0.0, 1.0)
    return np.column_stack([u, v]).astype(np.float32)


class _Forest:
    """What the export writes, split per tree, for the chosen leaves."""

    def __init__(self, scene: Scene, cache: Cache, leaves: str):
        top = cache.topology
        self.trees = top.tree_count
        self.foliage = None
        self._recent: dict[int, tuple] = {}  # frame -> (leaf, bark, wind force): see positions
        leaf_tree = top.leaf_vertex_tree.astype(np.int64)
        leaf_rest = top.leaf_rest_positions
        leaf_uv = _leaf_uv(leaf_rest.astype(np.float64), top.leaf_vertex_leaf.astype(np.int64),
                           top.leaf_vertex_petiole)
        leaf_tris = top.leaf_triangles
        if leaves == "rendered":
            from .render.foliage import Foliage  # what the renderer draws, built as it builds it
            self.foliage = Foliage.for_scene(scene, top)
            leaf_tree = self.foliage.replicate(leaf_tree)
            leaf_uv = self.foliage.replicate(leaf_uv)
            leaf_rest = self.foliage.positions(leaf_rest)
            leaf_tris = self.foliage.triangles(leaf_tris)
        self.leaf = _split(leaf_tree, leaf_tris.astype(np.int64), self.trees)
        self.leaf_rest = leaf_rest.astype(np.float32)
        self.leaf_uv = leaf_uv
        branch_tree = top.branch_vertex_tree.astype(np.int64)
        self.bark = _split(branch_tree, top.branch_triangles.astype(np.int64), self.trees)
        self.bark_rest = top.branch_rest_positions.astype(np.float32)
        self.bark_uv = bark_uv(self.bark_rest.astype(np.float64), branch_tree, self.trees)
        self.topology = top

    def positions(self, cache: Cache, f: int) -> tuple[np.ndarray, np.ndarray]:
        """(leaf, bark) exported vertex positions of cached frame f (float32: the cache's decode).
        A clip reads its frame and both neighbours (velocities): the last three are kept, so that
        each frame is decoded, and its leaf copies placed, once."""
        if f not in self._recent:
            frame = cache.frame(f)
            leaf = frame.leaf_positions if self.foliage is None else self.foliage.positions(frame.leaf_positions)
            self._recent[f] = (leaf.astype(np.float32, copy=False), frame.branch_positions, frame.particle_wind_force)
            while len(self._recent) > 3:
                del self._recent[min(self._recent)]
        return self._recent[f][:2]

    def wind(self, cache: Cache, f: int) -> tuple[np.ndarray, np.ndarray]:
        """(leaf, bark) |F_big| of each vertex's voxel particle at cached frame f (m/s^2; zeros without a wind)."""
        self.positions(cache, f)
        leaf, bark = vertex_wind(self._recent[f][2], self.topology)
        if self.foliage is not None:
            leaf = self.foliage.replicate(leaf)
        return leaf.astype(np.float32), bark.astype(np.float32)

    @property
    def vertices(self) -> int:
        return len(self.leaf.index) + len(self.bark.index)


def _parts(forest: _Forest):
    """(tree, part name, _Part) of every mesh, in prim order."""
    for t in range(forest.trees):
        yield t, "bark", forest.bark
        yield t, "leaves", forest.leaf


def _prim_path(tree: int, part: str) -> str:
    return f"/forest/{tree_name(tree)}/{part}"


def _extent(points: np.ndarray) -> np.ndarray:
    if len(points) == 0:
        return np.zeros((2, 3), np.float32)
    return np.stack([points.min(0), points.max(0)]).astype(np.float32)


def _clip_paths(output: Path) -> tuple[Path, str, str, str]:
    """(clip folder, and relative to the top layer: template asset path, manifest, topology)."""
    folder = output.with_name(output.stem + ".clips")
    return (folder, f"./{folder.name}/frame.####.usdc", f"./{folder.name}/manifest.usda",
            f"./{folder.name}/topology.usdc")


def _animated(velocities: bool) -> list[tuple[str, str]]:
    """(attribute, Sdf type name) of what each clip holds per mesh."""
    out = [("points", "point3f[]"), ("extent", "float3[]"), ("primvars:wind_matte", "float[]")]
    if velocities:
        out.append(("velocities", "vector3f[]"))
    return out


def _identity(scene: Scene, cache: Cache, leaves: str, velocities: bool) -> dict:
    return {"scene_hash": cache.scene_hash, "render_hash": scene.hash(render=True), "leaves": leaves,
            "velocities": bool(velocities), "trees": cache.topology.tree_count, "version": __version__}


def _write_layer(layer, path: Path) -> int:
    with atomic_output(path, suffix=path.suffix) as tmp:
        if not layer.Export(tmp):
            raise CacheError(f"{path}: USD could not write the layer")
    return path.stat().st_size


def _camera_matrix(pose):
    from pxr import Gf
    camera_to_world = np.linalg.inv(pose.world_to_camera())
    return Gf.Matrix4d(*camera_to_world.T.flatten().tolist())  # USD: row vectors


def _write_topology(scene: Scene, cache: Cache, forest: _Forest, path: Path) -> int:
    from pxr import Gf, Kind, Sdf, Usd, UsdGeom, Vt

    frames = scene.frame_list
    stage = Usd.Stage.CreateInMemory("topology.usdc")
    root = UsdGeom.Xform.Define(stage, "/forest")
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.assembly)
    template_ids = cache.topology.tree_template
    for t in range(forest.trees):
        tree = UsdGeom.Xform.Define(stage, f"/forest/{tree_name(t)}")
        Usd.ModelAPI(tree.GetPrim()).SetKind(Kind.Tokens.component)
        tree.GetPrim().CreateAttribute("clsway:template", Sdf.ValueTypeNames.Int, custom=True).Set(int(template_ids[t]))
    for t, part, split in _parts(forest):
        rest_all, uv_all = (forest.bark_rest, forest.bark_uv) if part == "bark" else (forest.leaf_rest, forest.leaf_uv)
        index = split.index[split.start[t]:split.start[t + 1]]
        rest = np.ascontiguousarray(rest_all[index])
        tris = split.triangles[t]
        mesh = UsdGeom.Mesh.Define(stage, _prim_path(t, part))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(tris.reshape(-1))))
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest))  # the rest pose where no clip is
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(rest)))
        mesh.CreateDoubleSidedAttr(part == "leaves")
        api = UsdGeom.PrimvarsAPI(mesh)
        api.CreatePrimvar("rest", Sdf.ValueTypeNames.Point3fArray, UsdGeom.Tokens.vertex).Set(Vt.Vec3fArray.FromNumpy(rest))
        api.CreatePrimvar("tree_id", Sdf.ValueTypeNames.Int, UsdGeom.Tokens.constant).Set(int(t))
        api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv_all[index])))
        api.CreatePrimvar("wind_matte", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
    # the camera the renderer uses, every frame of the scene (it depends only on the scene and the rest pose)
    aspect = scene.render.resolution[0] / scene.render.resolution[1]
    points = framing_points(cache.topology)  # what the renderer's automatic camera frames
    camera = UsdGeom.Camera.Define(stage, "/forest/camera")
    aperture = 36.0  # mm, a full-frame width: focal lengths then read as on a 35 mm camera
    camera.CreateHorizontalApertureAttr(aperture)
    camera.CreateVerticalApertureAttr(aperture / aspect)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.1, 10000.0))
    transform = camera.AddTransformOp()
    focal = camera.CreateFocalLengthAttr()
    for f in frames if scene.camera.keys else frames[:1]:
        pose = pose_at(scene.camera, f, points, aspect)
        when = Usd.TimeCode(f) if scene.camera.keys else Usd.TimeCode.Default()
        transform.Set(_camera_matrix(pose), when)
        focal.Set(0.5 * aperture / math.tan(math.radians(pose.fov) / 2), when)
    for w, spec in enumerate(scene.wind):
        _define_wind_path(stage, f"/forest/wind_{w}", spec)
    _stage_metadata(stage.GetRootLayer(), scene)
    return _write_layer(stage.GetRootLayer(), path)


def _stage_metadata(layer, scene: Scene) -> None:
    frames = scene.frame_list
    layer.defaultPrim = "forest"
    layer.timeCodesPerSecond = layer.framesPerSecond = float(scene.time.fps)
    layer.startTimeCode, layer.endTimeCode = float(frames[0]), float(frames[-1])
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    layer.pseudoRoot.SetInfo("upAxis", "Y")


def _write_top(scene: Scene, output: Path, identity: dict) -> int:
    from pxr import Sdf
    _, template, manifest, topology = _clip_paths(output)
    frames = scene.frame_list
    layer = Sdf.Layer.CreateAnonymous(output.suffix)
    layer.subLayerPaths.append(topology)
    _stage_metadata(layer, scene)
    layer.customLayerData = {"clsway": json.dumps(identity, sort_keys=True)}
    root = Sdf.CreatePrimInLayer(layer, "/forest")
    root.specifier = Sdf.SpecifierOver
    root.SetInfo("clips", {"default": {
        "templateAssetPath": template, "templateStartTime": float(frames[0]), "templateEndTime": float(frames[-1]),
        "templateStride": 1.0, "primPath": "/forest", "manifestAssetPath": Sdf.AssetPath(manifest)}})
    return _write_layer(layer, output)


def _write_manifest(forest: _Forest, path: Path, velocities: bool) -> None:
    from pxr import Sdf
    layer = Sdf.Layer.CreateAnonymous(".usda")
    for t, part, _ in _parts(forest):
        prim = Sdf.CreatePrimInLayer(layer, _prim_path(t, part))
        prim.specifier = Sdf.SpecifierOver
        for name, type_name in _animated(velocities):
            Sdf.AttributeSpec(prim, name, Sdf.ValueTypeNames.Find(type_name), Sdf.VariabilityVarying)
    _write_layer(layer, path)


def _velocity(prev, now, nxt, fps: float):
    """Central differences (m/s) over the neighbour frames, one-sided where one is missing."""
    if prev is not None and nxt is not None:
        return (nxt - prev) * (0.5 * fps)
    if nxt is not None:
        return (nxt - now) * fps
    if prev is not None:
        return (now - prev) * fps
    return np.zeros_like(now)


def _write_clip(forest: _Forest, cache: Cache, f: int, path: Path, velocities: bool, fps: float, cached: set) -> int:
    from pxr import Sdf, Vt
    leaf, bark = forest.positions(cache, f)
    leaf_wind, bark_wind = forest.wind(cache, f)
    if velocities:
        near = {g: forest.positions(cache, g) if g in cached else None for g in (f - 1, f + 1)}
        leaf_vel = _velocity(None if near[f - 1] is None else near[f - 1][0], leaf,
                             None if near[f + 1] is None else near[f + 1][0], fps)
        bark_vel = _velocity(None if near[f - 1] is None else near[f - 1][1], bark,
                             None if near[f + 1] is None else near[f + 1][1], fps)
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    types = {name: Sdf.ValueTypeNames.Find(type_name) for name, type_name in _animated(velocities)}
    for t, part, split in _parts(forest):
        index = split.index[split.start[t]:split.start[t + 1]]
        pos_all, wind_all = (bark, bark_wind) if part == "bark" else (leaf, leaf_wind)
        pos = np.ascontiguousarray(pos_all[index])
        values = {"points": Vt.Vec3fArray.FromNumpy(pos), "extent": Vt.Vec3fArray.FromNumpy(_extent(pos)),
                  "primvars:wind_matte": Vt.FloatArray.FromNumpy(np.ascontiguousarray(wind_all[index]))}
        if velocities:
            vel_all = bark_vel if part == "bark" else leaf_vel
            values["velocities"] = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vel_all[index].astype(np.float32)))
        prim = Sdf.CreatePrimInLayer(layer, _prim_path(t, part))
        prim.specifier = Sdf.SpecifierOver
        for name, value in values.items():
            attr = Sdf.AttributeSpec(prim, name, types[name], Sdf.VariabilityVarying)
            layer.SetTimeSample(attr.path, float(f), value)
    return _write_layer(layer, path)


def export_usd(scene: Scene | str | Path, cache, output, frames=None, leaves: str = "simulated",
               velocities: bool = False, progress: bool = True, log=None) -> UsdStats:
    """Write ``frames`` (default: every frame in the cache) of ``cache`` (folder or Cache) as the
    USD cache ``output`` (its top layer; the clips go beside it in ``<stem>.clips/``).
    ``leaves``: ``simulated`` (the simulation's leaves) or ``rendered`` (the leaf copies the
    renderer draws, render.leaf_copies of each). ``velocities``: also per-vertex velocities
    (m/s), 12 more bytes a vertex and frame: off by default, so that the paper's 300 frames of 200
    trees (133 MB a frame without them, 261 MB with) fit on a disk. A top layer left by an export
    with other options or of another scene is an error (delete it or choose another output); so
    is an export that would not fit on the output's disk (checked before anything is written)."""
    try:
        import pxr  # noqa: F401
    except ImportError:
        raise UsdError("USD export needs usd-core (pip install usd-core)") from None
    if leaves not in LEAVES:
        raise UsdError(f"leaves must be one of {', '.join(LEAVES)}, got {leaves!r}")
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    from .render.sequence import checked_cache, frames_to_render
    cache = checked_cache(scene, cache)
    todo = frames_to_render(cache, frames)
    output = Path(output)
    if output.suffix not in (".usd", ".usdc", ".usda"):
        raise UsdError(f"{output}: the output must end in .usd, .usdc or .usda")
    outside = [f for f in todo if f not in scene.frame_list]
    if outside:
        raise UsdError(f"frames {outside[:5]} are outside the scene's range {scene.time.frames}: the clips "
                       "of the top layer cover only that range")
    identity = _identity(scene, cache, leaves, velocities)
    stats = UsdStats()
    forest = _Forest(scene, cache, leaves)
    stats.vertices = forest.vertices
    need = len(todo) * forest.vertices * (BYTES_PER_VERTEX + (12 if velocities else 0))
    where = next(p for p in (output.parent, *output.parent.parents) if p.exists())
    free = shutil.disk_usage(where).free
    if need > free:
        raise UsdError(f"{output}: {len(todo)} frames of {forest.vertices:,} vertices need about {need / 1e9:.1f} GB, "
                       f"and {where} has {free / 1e9:.1f} GB free: export fewer frames"
                       + (", or leave out --velocities" if velocities else ""))
    folder = _clip_paths(output)[0]
    if output.exists():
        from pxr import Sdf
        layer = Sdf.Layer.OpenAsAnonymous(str(output))
        found = json.loads(layer.customLayerData.get("clsway", "{}")) if layer is not None else {}
        if {k: v for k, v in found.items() if k != "version"} != {k: v for k, v in identity.items() if k != "version"}:
            raise UsdError(f"{output}: written by another export (scene or options differ: {found or 'not clsway'}); "
                           "delete it or choose another output")
        stats.top_bytes = output.stat().st_size + (folder / "topology.usdc").stat().st_size
    else:  # the top layer last: where it exists, its topology and manifest do
        stats.top_bytes = _write_topology(scene, cache, forest, folder / "topology.usdc")
        _write_manifest(forest, folder / "manifest.usda", velocities)
        stats.top_bytes += _write_top(scene, output, identity)
    cached = set(cache.frames)
    bar = Progress(len(todo), enabled=progress)
    try:
        for f in todo:
            t0 = time.perf_counter()
            size = _write_clip(forest, cache, f, folder / f"frame.{f:04d}.usdc", velocities, scene.time.fps, cached)
            stats.frames.append(f)
            stats.clip_bytes.append(size)
            stats.seconds.append(round(time.perf_counter() - t0, 3))
            bar.update()
            if log:
                log({"frame": f, "bytes": size, "seconds": stats.seconds[-1]})
    finally:
        bar.close()
    return stats


def export_layout(scene: Scene | str | Path, output) -> dict:
    """The scene as light proxies to draw wind paths over in a DCC (``clsway layout``): per tree a
    trunk (a cylinder) and a crown hull (its outline in plan, extruded from the crown's bottom to
    its top), the ground (the forest's area, or 100 m around it), the camera at its first key (or
    the automatic one at frame 1) and every wind path as simulated (a linear curve every 25 cm).
    No simulation. metersPerUnit 1, Y up; written atomically. Returns what it wrote."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    output = Path(output)
    if output.suffix not in (".usda", ".usdc", ".usd"):
        raise UsdError(f"{output}: a layout is a .usda, .usdc or .usd file")
    plan = forest_plan(scene)
    stage = Usd.Stage.CreateInMemory(output.name)
    root = UsdGeom.Xform.Define(stage, "/layout")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for t in plan["trees"]:
        base = f"/layout/{tree_name(t['index'])}"
        UsdGeom.Xform.Define(stage, base)
        trunk = UsdGeom.Cylinder.Define(stage, f"{base}/trunk")
        trunk.CreateAxisAttr(UsdGeom.Tokens.y)
        trunk.CreateRadiusAttr(float(t["trunk"]))
        height = float(t["bottom"]) + 0.5 * (float(t["top"]) - float(t["bottom"]))
        trunk.CreateHeightAttr(height)
        trunk.AddTranslateOp().Set(Gf.Vec3d(t["x"], 0.5 * height, t["z"]))
        outline = np.asarray(t["outline"], np.float64)
        n = len(outline)
        ring = lambda y: np.column_stack([outline[:, 0], np.full(n, y), outline[:, 1]])
        points = np.concatenate([ring(t["bottom"]), ring(t["top"])]).astype(np.float32)
        sides = [[k, (k + 1) % n, n + (k + 1) % n, n + k] for k in range(n)]
        faces = sides + [list(range(n - 1, -1, -1)), list(range(n, 2 * n))]
        crown = UsdGeom.Mesh.Define(stage, f"{base}/crown")
        crown.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        crown.CreateFaceVertexCountsAttr(Vt.IntArray([len(f) for f in faces]))
        crown.CreateFaceVertexIndicesAttr(Vt.IntArray([i for f in faces for i in f]))
        crown.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(points)))
        crown.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    xz = np.array([[t["x"], t["z"]] for t in plan["trees"]]) if plan["trees"] else np.zeros((1, 2))
    w, d = plan["area"]
    half = np.array([w, d]) / 2 if w > 0 and d > 0 else np.abs(xz).max(0) + 50.0
    ground = UsdGeom.Mesh.Define(stage, "/layout/ground")
    corners = np.array([[-half[0], 0, -half[1]], [half[0], 0, -half[1]], [half[0], 0, half[1]], [-half[0], 0, half[1]]], np.float32)
    ground.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(corners))
    ground.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    ground.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 3, 2, 1]))  # facing up
    ground.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(_extent(corners)))
    keys = sorted(scene.camera.keys, key=lambda k: k.frame)
    if keys:
        pose = CameraPose(np.array(keys[0].position, float), np.array(keys[0].target, float), keys[0].fov)
        camera = UsdGeom.Camera.Define(stage, "/layout/camera")
        aperture = 36.0
        aspect = scene.render.resolution[0] / scene.render.resolution[1]
        camera.CreateHorizontalApertureAttr(aperture)
        camera.CreateVerticalApertureAttr(aperture / aspect)
        camera.CreateFocalLengthAttr(0.5 * aperture / math.tan(math.radians(pose.fov) / 2))
        camera.CreateClippingRangeAttr(Gf.Vec2f(0.1, 10000.0))
        camera.AddTransformOp().Set(_camera_matrix(pose))
    for k, spec in enumerate(scene.wind):
        _define_wind_path(stage, f"/layout/wind_{k}", spec)
    root.GetPrim().CreateAttribute("clsway:scene", Sdf.ValueTypeNames.String, custom=True).Set(scene.scene.name)
    text = stage.GetRootLayer().ExportToString()
    with atomic_output(output, suffix=output.suffix) as tmp:
        layer = Sdf.Layer.CreateAnonymous(output.suffix)
        layer.ImportFromString(text)
        if not layer.Export(tmp):
            raise UsdError(f"{output}: USD could not write the layout")
    return {"trees": len(plan["trees"]), "winds": len(scene.wind), "camera": bool(keys), "path": str(output)}
