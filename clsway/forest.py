"""Forests: tree templates per species, and trees placed by seeded Poisson-disk sampling.

A tree is a template (shared topology) plus a transform: a turn about Y, a uniform scale and a
position on the ground. Trees never tilt, so each tree's box stays upright (Y is up).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneError
from .scene import Scene
from .trees import TreeTemplate, generate


@dataclass
class Forest:
    templates: list[TreeTemplate]
    tree_template: np.ndarray      # (T,) int32 template of each tree
    tree_position: np.ndarray      # (T,3) float32 m, trunk base in the world
    tree_scale: np.ndarray         # (T,) float32 uniform scale
    tree_transform: np.ndarray     # (T,12) float32 row-major 3x4: template frame -> world

    @property
    def tree_count(self) -> int:
        return len(self.tree_template)


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([p & 0xFFFFFFFF for p in parts]).generate_state(1)[0])


def _template(preset, seed, height, leaf_length, leaf_grid, name, obj, leaf_names) -> TreeTemplate:
    """The template of one species variant, from a cache that every build in this process shares.
    An OBJ's entry is keyed by its bytes, so an OBJ edited under a long ``clsway edit`` is read
    again. Each caller gets its own TreeTemplate over the shared arrays, which are read-only: one
    build cannot change another's trees in place."""
    content = hashlib.blake2b(Path(obj).read_bytes(), digest_size=16).digest() if obj else b""
    return dataclasses.replace(_template_cached(preset, seed, height, leaf_length, leaf_grid, name, obj, content, leaf_names))


@functools.lru_cache(maxsize=32)
def _template_cached(preset, seed, height, leaf_length, leaf_grid, name, obj, content, leaf_names) -> TreeTemplate:
    if obj:
        from .trees.obj import load_obj
        template = load_obj(Path(obj), leaf_names=leaf_names, name=name)
    else:
        template = generate(preset, seed, height=height, leaf_length=leaf_length, leaf_grid=leaf_grid, name=name)
    for array in template.arrays().values():
        array.flags.writeable = False
    return template


def clear_template_cache() -> None:
    """Forget the templates built so far in this process (benchmarks that time the build)."""
    _template_cached.cache_clear()


def build_templates(scene: Scene) -> tuple[list[TreeTemplate], list[int]]:
    templates, species = [], []
    for s, spec in enumerate(scene.trees):
        for v in range(_templates_of(spec)):
            name = spec.name or (Path(spec.obj).stem if spec.obj else spec.preset)
            obj = str(scene.resolve(spec.obj)) if spec.obj else ""
            templates.append(_template(spec.preset, _seed(scene.scene.seed, spec.seed + v, s), spec.height,
                                       spec.leaf_length, tuple(spec.leaf_grid), f"{name}.{v}", obj, tuple(spec.leaf_names)))
            species.append(s)
    return templates, species


def _templates_of(spec) -> int:
    return spec.variants if not spec.obj else 1


def template_presets(scene: Scene) -> list[str]:
    """The preset of each template, in build_templates' order ("" for an OBJ)."""
    return [spec.preset if not spec.obj else "" for spec in scene.trees for _ in range(_templates_of(spec))]


def template_species(scene: Scene) -> list[str]:
    """The species name of each template, in build_templates' order (the trees' species name,
    OBJ stem or preset; a second species of the same name gets its index after it)."""
    species, names = [], []
    for s, spec in enumerate(scene.trees):
        name = spec.name or (Path(spec.obj).stem if spec.obj else spec.preset)
        if name in species:
            name = f"{name}_{s}"
        species.append(name)
        names += [name] * _templates_of(spec)
    return names


def poisson_disk(width: float, depth: float, radius: float, rng: np.random.Generator, k: int = 30) -> np.ndarray:
    """Bridson's Poisson-disk sampling of a width x depth rectangle centred on the origin:
    (N,2) points no two closer than ``radius``, as many as fit."""
    if width <= 0 or depth <= 0:
        return np.zeros((1, 2))
    cell = radius / math.sqrt(2)
    gw, gd = math.ceil(width / cell), math.ceil(depth / cell)
    grid = -np.ones((gw, gd), np.int64)
    points = [rng.uniform((0, 0), (width, depth))]
    grid[int(points[0][0] / cell), int(points[0][1] / cell)] = 0
    active = [0]
    while active:
        a = active[int(rng.integers(len(active)))]
        base = points[a]
        placed = False
        for _ in range(k):
            r = radius * math.sqrt(rng.uniform(1, 4))
            t = rng.uniform(0, 2 * math.pi)
            q = base + r * np.array([math.cos(t), math.sin(t)])
            if not (0 <= q[0] < width and 0 <= q[1] < depth):
                continue
            gx, gz = int(q[0] / cell), int(q[1] / cell)
            near = grid[max(gx - 2, 0):gx + 3, max(gz - 2, 0):gz + 3]
            near = near[near >= 0]
            if len(near) and np.min(np.sum((np.asarray(points)[near] - q) ** 2, axis=1)) < radius * radius:
                continue
            grid[gx, gz] = len(points)
            active.append(len(points))
            points.append(q)
            placed = True
            break
        if not placed:
            active.remove(a)
    return np.asarray(points) - np.array([width, depth]) / 2


def transforms(position: np.ndarray, yaw: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(T,12) row-major 3x4 matrices: scale, then turn about +Y, then move."""
    c, s = np.cos(yaw) * scale, np.sin(yaw) * scale
    z, one = np.zeros_like(c), scale
    m = np.stack([c, z, s, position[:, 0],
                  z, one, z, position[:, 1],
                  -s, z, c, position[:, 2]], axis=1)
    return m.astype(np.float32)


def build_forest(scene: Scene) -> Forest:
    templates, species = build_templates(scene)
    spec = scene.forest
    origin = str(scene.source) if scene.source else "<python scene>"
    rng = np.random.default_rng(_seed(scene.scene.seed, 0xF0E57))
    width, depth = spec.area
    if spec.positions:
        if len(spec.positions) != spec.count:
            raise SceneError.at(origin, ("forest", "positions"), f"{len(spec.positions)} positions for forest.count = {spec.count}; "
                             "give one [x, z] per tree")
        xz = np.array(spec.positions, np.float64)
    else:
        if spec.count > 1 and (width <= 0 or depth <= 0):
            raise SceneError.at(origin, ("forest", "area"), f"{spec.count} trees need an area with both sides > 0, got {list(spec.area)}")
        candidates_expected = width * depth / spec.min_spacing ** 2
        if candidates_expected > 5e6:
            raise SceneError.at(origin, ("forest", "min_spacing"), f"{spec.min_spacing} m in an area of {width:g} x {depth:g} m "
                             f"would place about {candidates_expected:.3g} candidate trunks; raise min_spacing or shrink the area")
        candidates = poisson_disk(width, depth, spec.min_spacing, rng)
        if len(candidates) < spec.count:
            raise SceneError.at(origin, ("forest", "count"), f"only {len(candidates)} trees fit in area {list(spec.area)} m "
                             f"at min_spacing {spec.min_spacing} m, got count {spec.count}: enlarge forest.area or lower forest.min_spacing")
        xz = candidates[rng.permutation(len(candidates))[: spec.count]]
    weights = np.array([scene.trees[s].weight for s in species], float)
    # A species' weight is shared among its variants.
    counts = np.bincount(species, minlength=len(scene.trees))
    weights = weights / counts[species]
    tree_template = rng.choice(len(templates), size=spec.count, p=weights / weights.sum()).astype(np.int32)
    yaw = rng.uniform(0, 2 * math.pi, spec.count) if spec.random_yaw else np.zeros(spec.count)
    scale = 1.0 + rng.uniform(-spec.scale_variation, spec.scale_variation, spec.count)
    position = np.column_stack([xz[:, 0], np.zeros(spec.count), xz[:, 1]])
    return Forest(templates, tree_template, position.astype(np.float32), scale.astype(np.float32),
                  transforms(position, yaw, scale))
