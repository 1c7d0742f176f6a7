"""The render loop: every cached frame of a sequence path-traced to an EXR with its passes.

Every frame is rendered on its own from the cache (camera from the scene's keys or framed
automatically, seed from the scene seed and the frame), so a frame range split over processes or
machines gives the same frames. Mitsuba is touched only in the ``mitsuba_*`` modules.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from clsway import __version__
from clsway.cache import Cache, open_cache
from clsway.camera import CameraPose, framing_points, pose_at
from clsway.errors import CacheError, SceneError
from clsway.frames import Progress, as_frame_list
from clsway.scene import Scene, check_aovs, load_scene
from clsway.topology import vertex_wind

from .camera import project
from .exr import COMPRESSIONS, frame_path, is_complete, write_exr
from .foliage import Foliage, LeafLod, by_preset, leaf_trees

WIND_MATTE_SCALE = 5.0  # m/s^2: the wind matte is 1 - exp(-|F_big| / this)
BACKGROUND_Z = 1.0e10   # Z where no geometry is seen (as Blender writes it)


def frame_seed(scene_seed: int, frame: int) -> int:
    """The render seed of a frame: the same wherever and in whatever range it is rendered."""
    return (int(scene_seed) * 1_000_003 + int(frame) * 7919) & 0x7FFFFFFF


def seed_frame(camera, mode: str, frame: int, points: np.ndarray, aspect: float) -> int:
    """The frame number a frame's sampler seed is drawn from (``render.seed_mode``): its own
    (``frame``), 0 (``fixed``), or the first frame of the camera's hold it belongs to (``camera``:
    0 where the camera has not moved since its first key, so a locked-off shot is ``fixed``)."""
    if mode == "frame":
        return frame
    if mode == "fixed" or len(camera.keys) < 2:
        return 0
    first_key = min(k.frame for k in camera.keys)
    still = lambda a, b: (np.array_equal(a.position, b.position) and np.array_equal(a.target, b.target)
                          and a.fov == b.fov)
    f, pose = frame, pose_at(camera, frame, points, aspect)
    while f > first_key:
        before = pose_at(camera, f - 1, points, aspect)
        if not still(before, pose):
            return f
        f, pose = f - 1, before
    return 0


@dataclass
class RenderStats:
    variant: str = ""
    variant_reason: str = ""
    triangles: int = 0
    build_seconds: float = 0.0
    build_bvh_seconds: float = 0.0  # of build_seconds: Embree's first build
    frames: list[dict] = field(default_factory=list)  # per frame: its index, FRAME_PARTS and total (s), rss_mb


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 2**20
    except OSError:
        return float("nan")


def _camera_depth_factor(pose: CameraPose, width: int, height: int) -> np.ndarray:
    """Per pixel: camera-space depth per unit of distance along the pixel's central ray."""
    tan_x = math.tan(math.radians(pose.fov) / 2)
    tan_y = tan_x * height / width
    x = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_x
    y = ((np.arange(height) + 0.5) / height * 2 - 1) * tan_y
    return 1.0 / np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2)


def compose_channels(beauty: np.ndarray, aov: dict, tree: np.ndarray, pose: CameraPose, aovs, half: bool) -> dict:
    """The EXR channels of one frame from the renderer's raw passes."""
    rgba = beauty.astype(np.float16 if half else np.float32)
    out = {"R": rgba[..., 0], "G": rgba[..., 1], "B": rgba[..., 2], "A": rgba[..., 3]}
    cov = aov["coverage"]
    seen = cov > 0
    safe = np.where(seen, cov, 1.0)
    f16 = np.float16 if half else np.float32
    if "Z" in aovs:
        h, w = cov.shape
        z = aov["distance"] / safe * _camera_depth_factor(pose, w, h)
        out["Z"] = np.where(seen, z, BACKGROUND_Z).astype(np.float32)  # depth stays float: half loses cm at 100 m
    if "N" in aovs:
        n = np.stack([aov["n.x"], aov["n.y"], aov["n.z"]], -1)
        n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        for k, c in enumerate("XYZ"):
            out[f"N.{c}"] = np.where(seen, n[..., k], 0).astype(f16)
    if "albedo" in aovs:
        for c, k in zip("RGB", "rgb"):
            out[f"albedo.{c}"] = aov[f"albedo.{k}"].astype(f16)
    if "tree" in aovs:
        out["tree.id"] = np.rint(tree).astype(np.float32)  # whole numbers: tree index + 1, 0 for no tree
    if "wind" in aovs:
        mean = aov["wind"] / safe
        out["wind.matte"] = (cov * (1.0 - np.exp(-mean / WIND_MATTE_SCALE))).astype(f16)
    if "sky" in aovs:
        for c, k in zip("RGB", "rgb"):
            out[f"sky.{c}"] = aov[f"sky.{k}"].astype(f16)
    if "shadow" in aovs:
        out["ground.matte"] = aov["ground"].astype(f16)
        out["ground.shadow"] = aov["shadow"].astype(f16)
    return out


def forest_look(scene: Scene, topology, foliage: Foliage):
    """(rendered leaf vertex colours, ground textures or None for a flat ground, bark albedo or
    None for flat bark) for the renderer."""
    from .look import bark_texture, ground_textures, leaf_colours
    spec = scene.render
    by_tree = by_preset(scene, topology, spec.conifer_color, spec.leaf_color)
    colour = leaf_colours(by_tree, leaf_trees(topology), foliage.leaf_count, foliage.copies, spec.leaf_color_variation,
                          scene.scene.seed)[foliage.rendered_leaf()]
    ground = ground_textures(spec.ground_color, spec.ground_variation, scene.scene.seed) if spec.ground_variation > 0 else None
    bark = bark_texture(spec.bark_color, spec.bark_variation, scene.scene.seed) if spec.bark_variation > 0 else None
    return colour, ground, bark


def motion_vectors(first: dict, pose: CameraPose, pose_next: CameraPose, pose_prev: CameraPose, width: int,
                   height: int, has_next: bool, has_prev: bool) -> dict:
    """``forward.u/v`` (the surface point's screen position at frame f+1 minus at f) and
    ``backward.u/v`` (at f-1 minus at f), in pixels, +u right, +v up (Nuke's convention), from a
    one-sample pass (``first``: the AOV integrator's p, next and prev, unfiltered); zero on the
    sky and where the neighbour frame is missing."""
    hit = first["coverage"] > 0
    p = np.stack([first["p.x"], first["p.y"], first["p.z"]], -1)[hit].astype(np.float64)
    here, _ = project(p, pose.world_to_ndc(width, height), width, height)
    out = {}
    for name, when, other_pose, present in (("forward", "next", pose_next, has_next),
                                            ("backward", "prev", pose_prev, has_prev)):
        u = np.zeros((height, width), np.float32)
        v = np.zeros((height, width), np.float32)
        if present and len(p):
            q = np.stack([first[f"{when}.x"], first[f"{when}.y"], first[f"{when}.z"]], -1)[hit].astype(np.float64)
            there, front = project(q, other_pose.world_to_ndc(width, height), width, height)
            d = np.where(front[:, None], there - here, 0.0)
            u[hit] = d[:, 0]
            v[hit] = -d[:, 1]  # project() counts rows down; the vectors' +v is up
        out[f"{name}.u"], out[f"{name}.v"] = u, v
    return out


LOSSY_COMPRESSIONS = ("dwaa", "dwab")
CRYPTO_SIDE = 4  # the Cryptomatte coverage counts CRYPTO_SIDE^2 = 16 ID samples a pixel (at least render.aov_spp)


@dataclass
class CryptoNames:
    """What the Cryptomatte layers number, resolved once per sequence."""
    layers: dict          # layer -> names: trees (as the USD's prims), materials, species
    tree_asset: np.ndarray  # (T,) int64 index into layers["CryptoAsset"] of each tree's species


def cryptomatte_names(scene: Scene, topology) -> CryptoNames:
    from clsway.forest import template_species
    from clsway.names import tree_name
    per_template = template_species(scene)
    species = sorted(set(per_template))
    template_asset = np.array([species.index(n) for n in per_template], np.int64)
    return CryptoNames({"CryptoObject": [tree_name(t) for t in range(topology.tree_count)],
                        "CryptoMaterial": ["bark", "leaf"], "CryptoAsset": species},
                       template_asset[topology.tree_template.astype(np.int64)])


def cryptomatte_layers(forest, names: CryptoNames, side: int, seed: int) -> tuple[dict, dict]:
    """CryptoObject, CryptoMaterial and CryptoAsset from side x side one-sample ID samples a pixel."""
    from .cryptomatte import layer
    ids = forest.id_samples(side, seed)
    tree = np.rint(ids["tree"]).astype(np.int64) - 1   # -1: no tree
    part = np.rint(ids["part"]).astype(np.int64)
    hit = tree >= 0
    by_layer = {"CryptoObject": np.where(hit, tree, -1), "CryptoMaterial": np.where(hit, part, -1),
                "CryptoAsset": np.where(hit, names.tree_asset[np.where(hit, tree, 0)], -1)}
    channels, header = {}, {}
    for name, index in by_layer.items():
        c, h = layer(name, index, names.layers[name])
        channels.update(c)
        header.update(h)
    return channels, header


def frames_to_render(cache: Cache, frames) -> list[int]:
    frame_list = as_frame_list(frames, cache.frames)
    cached = set(cache.frames)
    missing = [f for f in frame_list if f not in cached]
    if missing:
        raise CacheError(f"{cache.dir}: frames {missing[:5]}{'...' if len(missing) > 5 else ''} are not in the cache "
                         f"({len(cache.frames)} frames: {cache.frames[0] if cache.frames else '-'}"
                         f"-{cache.frames[-1] if cache.frames else '-'})")
    return frame_list


def checked_cache(scene: Scene, cache) -> Cache:
    cache = cache if isinstance(cache, Cache) else open_cache(cache)
    if cache.scene_hash != scene.hash():
        raise CacheError(f"{cache.dir}: this cache was simulated from another scene (hash {cache.scene_hash}, "
                         f"the scene's is {scene.hash()}); simulate it again or pass the scene it came from")
    return cache


@dataclass
class _Job:
    """One sequence's settings, resolved and checked before anything is built."""
    scene: Scene
    output: str
    width: int
    height: int
    spp: int
    aovs: list
    half: bool
    compression: str
    crypto_names: "CryptoNames | None" = None


FRAME_PARTS = ("place", "handover", "bvh", "beauty", "aov", "ids", "crypto", "vectors", "write")
"""A frame's timed parts, in RenderStats.frames and the render's log: placing the rendered leaves
(only the frames not placed already: a frame's placement is its neighbours' next and previous),
handing the buffers to Mitsuba (its update, less the BVH), the BVH build (Embree's own figure),
the beauty, the AOV integrator's pass, the one-sample ID pass (tree matte, vectors), the
Cryptomatte ID pass, the motion vectors, and composing and writing the EXR."""


def leaf_lod(spec, pose: CameraPose, width: int):
    """A frame's level of detail for the rendered leaves (None where render.leaf_lod_pixels is 0)."""
    if spec.leaf_lod_pixels <= 0:
        return None
    return LeafLod(np.asarray(pose.position, np.float64), width / (2 * math.tan(math.radians(pose.fov) / 2)),
                   float(spec.leaf_lod_pixels))


def _render_frame(job: _Job, forest, foliage: Foliage, cache: Cache, index: int, points, software: str,
                  variant: str) -> dict:
    """Render and write one frame; returns its timings (FRAME_PARTS, seconds)."""
    from .mitsuba_adapter import REC709_CHROMATICITIES
    scene, spec = job.scene, job.scene.render
    took = dict.fromkeys(FRAME_PARTS, 0.0)
    clock = [time.perf_counter()]

    def lap(part):
        now = time.perf_counter()
        took[part] += now - clock[0]
        clock[0] = now

    frame = cache.frame(index)
    aspect = job.width / job.height
    pose = pose_at(scene.camera, index, points, aspect)
    leaf_wind, branch_wind = vertex_wind(frame.particle_wind_force, cache.topology)
    # each frame is placed as its own camera sees it (its level of detail), so that the placement
    # a frame renders is the one its neighbours' vectors read: placed once, kept for both
    leaves = foliage.placed(index, frame.leaf_positions, leaf_lod(spec, pose, job.width))
    near = {}
    if "vectors" in job.aovs:
        cached = set(cache.frames)
        for when, other in (("next", index + 1), ("prev", index - 1)):
            if other in cached:
                f = cache.frame(other)
                lod = leaf_lod(spec, pose_at(scene.camera, other, points, aspect), job.width)
                near[when] = (foliage.placed(other, f.leaf_positions, lod), f.branch_positions)
    lap("place")
    took.update(forest.set_frame(leaves, frame.branch_positions, leaf_wind, branch_wind, pose, near))
    clock[0] = time.perf_counter()
    seed = frame_seed(scene.scene.seed + spec.seed, seed_frame(scene.camera, spec.seed_mode, index, points, aspect))
    groups = {}
    if spec.light_groups:
        # one seed for both: the same camera samples, so both alphas are the beauty's
        groups = {"sun": forest.beauty(job.spp, seed, "sun"), "skylight": forest.beauty(job.spp, seed, "sky")}
        beauty = groups["sun"].copy()
        beauty[..., :3] += groups["skylight"][..., :3]
    else:
        beauty = forest.beauty(job.spp, seed)
    lap("beauty")
    aov = forest.aovs(spec.aov_spp, seed + 1) if job.aovs else None
    lap("aov")
    first = forest.aovs(1, seed + 2) if {"tree", "vectors"} & set(job.aovs) else None
    tree = first["tree"] if "tree" in job.aovs else None
    lap("ids")
    channels = compose_channels(beauty, aov, tree, pose, job.aovs, job.half) if aov is not None else \
        compose_channels(beauty, {"coverage": beauty[..., 3]}, None, pose, [], job.half)
    for name, rgba in groups.items():
        for k, c in enumerate("RGB"):
            channels[f"{name}.{c}"] = rgba[..., k].astype(np.float16 if job.half else np.float32)
    if spec.denoise:
        from .denoise import denoise
        clean = denoise(beauty[..., :3], aov)
        for k, c in enumerate("RGB"):
            channels[f"denoised.{c}"] = clean[..., k].astype(np.float16 if job.half else np.float32)
    attributes = {
        "software": software, "clsway/frame": int(index), "clsway/spp": int(job.spp), "clsway/seed": int(seed),
        "clsway/scene": scene.scene.name, "clsway/scene_hash": scene.hash(), "clsway/render_hash": scene.hash(render=True),
        "clsway/fps": float(scene.time.fps), "clsway/fov": float(pose.fov), "clsway/variant": variant,
        "chromaticities": REC709_CHROMATICITIES,  # scene-linear Rec.709 primaries, D65 white
        "clsway/exposure": float(forest.exposure), "clsway/exposure_metered": int(forest.exposure_metered),
        "worldToCamera": pose.world_to_camera().astype(np.float32),
        "worldToNDC": pose.world_to_ndc(job.width, job.height).astype(np.float32),
    }
    lap("write")
    if "crypto" in job.aovs:
        side = max(CRYPTO_SIDE, math.ceil(math.sqrt(spec.aov_spp)))
        crypto_channels, crypto_header = cryptomatte_layers(forest, job.crypto_names, side, seed + 3)
        channels.update(crypto_channels)
        attributes.update(crypto_header)
        lap("crypto")
    if "vectors" in job.aovs:
        channels.update(motion_vectors(first, pose, pose_at(scene.camera, index + 1, points, aspect),
                                       pose_at(scene.camera, index - 1, points, aspect), job.width, job.height,
                                       "next" in near, "prev" in near))
        attributes["clsway/vectors"] = "pixels; forward = at f+1 minus at f, backward = at f-1 minus at f; +u right, +v up"
        attributes["clsway/vectors_forward"] = int("next" in near)   # 0: frame f+1 not in the cache, zeros
        attributes["clsway/vectors_backward"] = int("prev" in near)
        lap("vectors")
    write_exr(frame_path(job.output, index), channels, attributes, job.compression)
    lap("write")
    return {"frame": index, **{part: round(took[part], 3) for part in FRAME_PARTS},
            "total": round(sum(took.values()), 3), "rss_mb": round(_rss_mb(), 1)}


def frame_timings_line(timings: dict) -> str:
    """One frame's timings as the render's log states them."""
    parts = " ".join(f"{part} {timings[part]:.2f}" for part in FRAME_PARTS)
    return f"render: frame {timings['frame']}: {timings['total']:.2f} s ({parts}; rss {timings['rss_mb']:.0f} MB)"


def render_sequence(scene, cache, output: str, frames=None, spp: int | None = None, resolution=None, aovs=None,
                    half: bool = True, compression: str = "zip", skip_existing: bool = False, progress: bool = True,
                    variant: str | None = None, log=None, timings: bool = True) -> RenderStats:
    """Render ``frames`` (default: every frame in the cache) of ``cache`` (folder or Cache) to
    EXRs named by ``output`` (``out/forest.####.exr``). Raises InputError (SceneError,
    PatternError, FrameRangeError) for bad input, CacheError/ExrError/RenderSetupError otherwise.
    Each frame's timings (FRAME_PARTS) go to RenderStats.frames and, with ``timings``, to ``log``."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    cache = checked_cache(scene, cache)
    frame_list = frames_to_render(cache, frames)
    frame_path(output, 0)  # a bad pattern fails before anything is built
    spec = scene.render
    width, height = resolution or spec.resolution
    job = _Job(scene, output, int(width), int(height), spp or spec.spp, list(spec.aovs if aovs is None else aovs),
               half, compression)
    if problem := check_aovs(tuple(job.aovs)):
        raise SceneError(f"--aovs: {problem}")
    if compression not in COMPRESSIONS:
        raise SceneError(f"--compression: {compression!r} is not one of {', '.join(COMPRESSIONS)}")
    if "crypto" in job.aovs and compression in LOSSY_COMPRESSIONS:
        raise SceneError(f"--compression: {compression} is lossy, and Cryptomatte IDs are exact float bits: "
                         "choose zip, zips, piz, zstd or none, or drop crypto from --aovs")
    if "crypto" in job.aovs:
        job.crypto_names = cryptomatte_names(scene, cache.topology)
    if spec.denoise:
        if not {"albedo", "N"} <= set(job.aovs):
            raise SceneError("render.denoise: needs the albedo and N passes in --aovs (the denoiser is guided by them)")
        from .denoise import check_available
        check_available()
    todo = [f for f in frame_list if not (skip_existing and is_complete(frame_path(output, f)))]
    stats = RenderStats()
    if skip_existing and len(todo) < len(frame_list):
        log(f"render: {len(frame_list) - len(todo)} of {len(frame_list)} frames already written, skipped")
    if not todo:
        return stats
    from . import mitsuba_adapter as adapter
    stats.variant, stats.variant_reason = adapter.choose_variant(variant)
    log(f"render: Mitsuba variant {stats.variant} ({stats.variant_reason})")
    started = time.perf_counter()
    topology = cache.topology
    foliage = Foliage.for_scene(scene, topology)
    leaf_colour, ground, bark = forest_look(scene, topology, foliage)
    forest = adapter.MitsubaForest(topology, spec, job.width, job.height, stats.variant, foliage, leaf_colour, ground, bark)
    log(f"render: exposure {forest.exposure:+.2f} EV ({'metered: 18% grey ground at 0.18' if forest.exposure_metered else 'render.exposure'})")
    stats.triangles = forest.triangles
    stats.build_seconds = round(time.perf_counter() - started, 3)
    stats.build_bvh_seconds = round(forest.build_bvh_seconds, 3)
    log(f"render: scene built in {stats.build_seconds:.2f} s ({stats.triangles:,} triangles; "
        f"BVH {stats.build_bvh_seconds:.2f} s)")
    points = framing_points(topology)
    software = f"clsway {__version__} ({adapter.versions()}, {stats.variant})"
    bar = Progress(len(todo), enabled=progress)
    try:
        for index in todo:
            stats.frames.append(_render_frame(job, forest, foliage, cache, index, points, software, stats.variant))
            if timings:
                log(frame_timings_line(stats.frames[-1]))
            bar.update()
    finally:
        bar.close()
    return stats
