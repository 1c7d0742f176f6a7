"""Procedural trees after Weber & Penn, "Creation and Rendering of Realistic Trees" (SIGGRAPH 1995).

Written from the paper's formulas (stem length by ShapeRatio, child count, down angle, rotation,
curvature per segment, radius by Ratio/RatioPower with taper and trunk flare). Departures, for
this method's needs: one bone per curve segment (the IK/SSD skeleton), leaves as ``nu x nv``
mass-spring grids, and a fixed leaf count spread over the twigs by length so that the default
broadleaf has the paper's 17,304 leaf polygons.

Branches and leaves draw from separate random streams: changing a leaf parameter never moves
a branch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .template import TreeTemplate, concat, grid_leaf_topology


@dataclass(frozen=True)
class Level:
    """Weber & Penn's per-level parameters (angles in degrees), plus the mesh resolution."""
    length: float          # nLength: child length as a fraction (see _child_length)
    length_v: float        # nLengthV
    curve_res: int         # nCurveRes: segments, and bones, per stem
    curve: float           # nCurve: total curvature along the stem
    curve_back: float      # nCurveBack: curvature of the second half (0: none)
    curve_v: float         # nCurveV: random curvature per stem
    down_angle: float      # nDownAngle: angle from the parent axis
    down_angle_v: float    # nDownAngleV (< 0: varies along the parent, as in the paper)
    rotate: float          # nRotate: rotation about the parent axis between children
    rotate_v: float        # nRotateV
    branches: int          # nBranches: children of a stem of the level above
    sides: int             # ring vertices of the generalized cylinder
    ring_subdiv: int       # rings per segment (smoother bends under skinning)


@dataclass(frozen=True)
class Preset:
    name: str
    height: float          # m, trunk length (Scale * nLength[0])
    height_v: float        # m, random addition (ScaleV)
    shape: int             # Weber & Penn's Shape 0..7
    base_size: float       # BaseSize: fraction of the trunk without branches
    ratio: float           # Ratio: trunk radius / trunk length
    ratio_power: float     # RatioPower
    flare: float           # Flare
    taper: float           # radius falls by this fraction from base to tip
    levels: tuple[Level, ...]
    leaf_count: int        # leaves per tree, spread over the last level's stems by length
    leaf_length: float     # m
    leaf_width: float      # width / length
    leaf_down_angle: float
    leaf_down_angle_v: float
    leaf_rotate: float
    leaf_rotate_v: float
    leaf_droop: float      # blade curvature, fraction of the leaf length at the tip


PRESETS = {
    "broadleaf": Preset(
        name="broadleaf", height=12.0, height_v=0.0, shape=7, base_size=0.32, ratio=0.018, ratio_power=1.3,
        flare=0.6, taper=0.85,
        levels=(
            Level(1.0, 0.0, 8, 0.0, 0.0, 12.0, 0.0, 0.0, 0.0, 0.0, 1, 16, 2),
            Level(0.42, 0.05, 5, -25.0, 0.0, 40.0, 55.0, -35.0, 140.0, 15.0, 34, 8, 2),
            Level(0.45, 0.1, 3, -20.0, 0.0, 60.0, 45.0, 15.0, 140.0, 20.0, 24, 6, 1),
        ),
        leaf_count=2884, leaf_length=0.12, leaf_width=0.55,
        leaf_down_angle=50.0, leaf_down_angle_v=15.0, leaf_rotate=137.5, leaf_rotate_v=20.0, leaf_droop=0.12,
    ),
    "conifer": Preset(
        name="conifer", height=14.0, height_v=0.0, shape=0, base_size=0.12, ratio=0.016, ratio_power=1.2,
        flare=0.3, taper=0.9,
        levels=(
            Level(1.0, 0.0, 10, 0.0, 0.0, 6.0, 0.0, 0.0, 0.0, 0.0, 1, 14, 2),
            Level(0.32, 0.04, 4, 20.0, 0.0, 20.0, 78.0, -20.0, 137.5, 25.0, 72, 6, 1),
            Level(0.35, 0.1, 2, 0.0, 0.0, 30.0, 60.0, 10.0, 90.0, 30.0, 12, 4, 1),
        ),
        leaf_count=3000, leaf_length=0.14, leaf_width=0.25,
        leaf_down_angle=40.0, leaf_down_angle_v=10.0, leaf_rotate=90.0, leaf_rotate_v=30.0, leaf_droop=0.05,
    ),
}


def shape_ratio(shape: int, r: float) -> float:
    """Weber & Penn's ShapeRatio: envelope of child lengths along the trunk."""
    r = min(max(r, 0.0), 1.0)
    if shape == 0:
        return 0.2 + 0.8 * r
    if shape == 1:
        return 0.2 + 0.8 * math.sin(math.pi * r)
    if shape == 2:
        return 0.2 + 0.8 * math.sin(0.5 * math.pi * r)
    if shape == 3:
        return 1.0
    if shape == 4:
        return 0.5 + 0.5 * r
    if shape == 5:
        return r / 0.7 if r <= 0.7 else (1.0 - r) / 0.3
    if shape == 6:
        return 1.0 - 0.8 * r
    if shape == 7:
        return 0.5 + 0.5 * r / 0.7 if r <= 0.7 else 0.5 + 0.5 * (1.0 - r) / 0.3
    raise ValueError(f"shape must be 0..7, got {shape}")


def _rot(axis: np.ndarray, degrees: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    a = math.radians(degrees)
    x, y, z = axis
    c, s, t = math.cos(a), math.sin(a), 1 - math.cos(a)
    return np.array([[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                     [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                     [t * x * z - s * y, t * y * z + s * x, t * z * z + c]])


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


@dataclass
class _Stem:
    level: int
    joints: np.ndarray      # (n+1,3) positions along the stem
    frames: np.ndarray      # (n,3,3) columns (side, axis, normal) per segment
    length: float
    radius: float
    bones: list             # bone index per segment
    parent_length: float    # length of the stem it grows on (its own for the trunk)


class _Builder:
    def __init__(self, preset: Preset, rng: np.random.Generator):
        self.p = preset
        self.rng = rng
        self.stems: list[_Stem] = []
        self.bone_head, self.bone_tail, self.bone_parent = [], [], []

    def u(self, spread: float) -> float:
        """Uniform in [-spread, +spread] (the paper's ±V variations)."""
        return float(self.rng.uniform(-spread, spread)) if spread else 0.0

    def grow(self, level: int, origin, frame, length, radius, parent_bone, parent_length):
        lv = self.p.levels[level]
        n = lv.curve_res
        seg = length / n
        joints, frames, bones = [np.asarray(origin, float)], [], []
        frame = frame.copy()
        curve_v = self.u(lv.curve_v) / n
        for s in range(n):
            frames.append(frame.copy())
            head = joints[-1]
            tail = head + frame[:, 1] * seg
            bone = len(self.bone_parent)
            self.bone_head.append(head)
            self.bone_tail.append(tail)
            self.bone_parent.append(parent_bone)
            parent_bone = bone
            bones.append(bone)
            joints.append(tail)
            if lv.curve_back and s >= n // 2:
                bend = lv.curve_back / max(n - n // 2, 1)
            else:
                bend = (lv.curve / max(n // 2, 1) if lv.curve_back else lv.curve / n)
            frame = _rot(frame[:, 0], bend + curve_v + self.u(lv.curve_v / n * 0.3)) @ frame
        stem = _Stem(level, np.array(joints), np.array(frames), length, radius, bones, parent_length)
        self.stems.append(stem)
        if level + 1 < len(self.p.levels):
            self.children(stem)
        return stem

    def point_at(self, stem: _Stem, offset: float):
        """Position, segment index and segment frame at a distance along the stem."""
        n = len(stem.bones)
        t = min(max(offset / stem.length, 0.0), 1.0) * n
        s = min(int(t), n - 1)
        f = t - s
        pos = stem.joints[s] + (stem.joints[s + 1] - stem.joints[s]) * f
        return pos, s, stem.frames[s]

    def radius_at(self, stem: _Stem, offset: float) -> float:
        return stem.radius * (1.0 - self.p.taper * min(max(offset / stem.length, 0.0), 1.0))

    def children(self, parent: _Stem):
        level = parent.level + 1
        lv = self.p.levels[level]
        L = parent.length
        if parent.level == 0:
            count = lv.branches
            start = self.p.base_size * L
        else:
            prev = self.p.levels[parent.level]
            count = int(round(lv.branches * (0.2 + 0.8 * (L / parent.parent_length) / max(prev.length, 1e-6))))
            start = 0.1 * L
        if count <= 0:
            return
        spacing = (L - start) / count
        rotation = self.u(180.0)
        for c in range(count):
            offset = start + spacing * (c + 0.5 + self.u(0.3))
            if parent.level == 0:
                ratio = (L - offset) / max(L - start, 1e-6)
                length = L * (lv.length + self.u(lv.length_v)) * shape_ratio(self.p.shape, ratio)
            else:
                length = (lv.length + self.u(lv.length_v)) * (L - 0.6 * offset)
            if length <= 1e-3:
                continue
            pos, s, pframe = self.point_at(parent, offset)
            if lv.down_angle_v >= 0:
                down = lv.down_angle + self.u(lv.down_angle_v)
            else:
                ratio = (L - offset) / max(L - start, 1e-6)
                down = lv.down_angle + lv.down_angle_v * (1.0 - 2.0 * shape_ratio(0, ratio))
            rotation += lv.rotate + self.u(lv.rotate_v)
            axis = pframe[:, 1]
            spun = _rot(axis, rotation) @ pframe
            frame = _rot(spun[:, 0], down) @ spun
            radius = min(parent.radius * (length / L) ** self.p.ratio_power, self.radius_at(parent, offset) * 0.9)
            self.grow(level, pos, frame, length, max(radius, 1e-4), parent.bones[s], L)


def _branch_mesh(builder: _Builder):
    verts, tris, bones, weights = [], [], [], []
    polygons = 0
    base = 0
    p = builder.p
    for stem in builder.stems:
        lv = p.levels[stem.level]
        n, sub, sides = len(stem.bones), lv.ring_subdiv, lv.sides
        rings = n * sub + 1
        theta = 2 * np.pi * np.arange(sides) / sides
        side = stem.frames[0][:, 0]
        ring_verts = []
        for k in range(rings):
            s = min(k // sub, n - 1)
            f = (k - s * sub) / sub
            center = stem.joints[s] + (stem.joints[s + 1] - stem.joints[s]) * f
            direction = stem.frames[s][:, 1]
            if f == 0 and s > 0:
                direction = _unit(stem.frames[s - 1][:, 1] + direction)
            side = _unit(side - direction * np.dot(side, direction))  # parallel transport: no twist
            binormal = np.cross(direction, side)
            t = k / (rings - 1)
            radius = stem.radius * (1.0 - p.taper * t)
            if stem.level == 0 and p.flare:
                y = max(1.0 - 8.0 * t, 0.0)
                radius *= p.flare * (100.0 ** y - 1.0) / 100.0 + 1.0
            ring_verts.append(center + radius * (np.outer(np.cos(theta), side) + np.outer(np.sin(theta), binormal)))
            # Skin: blend with the neighbouring segment's bone near the joints.
            b, w = [stem.bones[s]], [1.0]
            if f < 0.5 and s > 0:
                b, w = [stem.bones[s], stem.bones[s - 1]], [0.5 + f, 0.5 - f]
            elif f > 0.5 and s < n - 1:
                b, w = [stem.bones[s], stem.bones[s + 1]], [1.5 - f, f - 0.5]
            elif f == 1.0 and s == n - 1:
                b, w = [stem.bones[s]], [1.0]
            b4 = (b + [b[0]] * 4)[:4]
            w4 = (w + [0.0] * 4)[:4]
            bones.append(np.tile(b4, (sides, 1)))
            weights.append(np.tile(w4, (sides, 1)))
        verts.append(np.concatenate(ring_verts))
        m = np.arange(sides)
        for k in range(rings - 1):
            a = base + k * sides + m
            b_ = base + k * sides + (m + 1) % sides
            c = a + sides
            d = b_ + sides
            # Interleaved (a,b,d),(a,d,c): each ring quad's two triangles are adjacent.
            tris.append(np.stack([np.stack([a, b_, d], 1), np.stack([a, d, c], 1)], 1).reshape(-1, 3))
        polygons += (rings - 1) * sides
        base += rings * sides
    return (concat(verts, np.float32, 3), concat(tris, np.int32, 3), polygons,
            concat(bones, np.int32, 4), concat(weights, np.float32, 4))


def _leaves(builder: _Builder, rng: np.random.Generator, leaf_count: int, leaf_length: float, nu: int, nv: int):
    p = builder.p
    twigs = [s for s in builder.stems if s.level == len(p.levels) - 1] or builder.stems
    lengths = np.array([t.length for t in twigs])
    # Spread the fixed leaf count over the twigs by length (largest remainders), deterministic.
    share = leaf_count * lengths / lengths.sum()
    per_twig = np.floor(share).astype(int)
    per_twig[np.argsort(-(share - per_twig), kind="stable")[: leaf_count - per_twig.sum()]] += 1
    pairs, kinds, cell_tris, weights = grid_leaf_topology(nu, nv)
    up = np.array([0.0, 1.0, 0.0])
    rows = np.arange(nv) / (nv - 1)
    cols = np.arange(nu) / (nu - 1) * 2.0 - 1.0
    profile = np.maximum(np.sin(np.pi * np.clip(rows * 0.92 + 0.04, 0, 1)) ** 0.7, 0.12)
    verts, leaf_bones = [], []
    for twig, count in zip(twigs, per_twig):
        phase = rng.uniform(0, 360)
        for c in range(count):
            offset = twig.length * (0.25 + 0.75 * (c + 0.5 + rng.uniform(-0.3, 0.3)) / count)
            pos, s, frame = builder.point_at(twig, offset)
            axis = frame[:, 1]
            spin = phase + c * p.leaf_rotate + rng.uniform(-p.leaf_rotate_v, p.leaf_rotate_v)
            spun = _rot(axis, spin) @ frame
            down = p.leaf_down_angle + rng.uniform(-p.leaf_down_angle_v, p.leaf_down_angle_v)
            direction = (_rot(spun[:, 0], down) @ spun)[:, 1]
            side = np.cross(up, direction)
            if np.linalg.norm(side) < 1e-3:
                side = spun[:, 0]
            side = _unit(side)
            side = _rot(direction, rng.uniform(-30, 30)) @ side
            normal = _unit(np.cross(side, direction))
            length = leaf_length * (1.0 + rng.uniform(-0.15, 0.15))
            radius = builder.radius_at(twig, offset)
            start = pos + direction * (radius + 0.12 * length)
            along = start + np.outer(rows * length, direction) - np.outer(p.leaf_droop * length * rows ** 2, normal)
            half = 0.5 * p.leaf_width * length * profile
            grid = along[:, None, :] + (half[:, None, None] * cols[None, :, None]) * side[None, None, :]
            verts.append(grid.reshape(-1, 3))
            leaf_bones.append(twig.bones[s])
    L = len(verts)
    per_leaf = nu * nv
    offsets = (np.arange(L) * per_leaf)
    leaf_vertex_rest = concat(verts, np.float32, 3)
    spring_pair = (pairs[None, :, :] + offsets[:, None, None]).reshape(-1, 2).astype(np.int32)
    w = np.tile(weights, L)
    return dict(
        leaf_vertex_rest=leaf_vertex_rest,
        leaf_vertex_start=(np.arange(L + 1) * per_leaf).astype(np.int32),
        leaf_vertex_weight=w.astype(np.float32),
        leaf_vertex_petiole=np.tile((np.arange(per_leaf) < nu).astype(np.uint8), L),
        leaf_triangles=(cell_tris[None] + offsets[:, None, None]).reshape(-1, 3).astype(np.int32),
        leaf_polygon_count=L * (nu - 1) * (nv - 1),
        leaf_bone=np.array(leaf_bones, np.int32),
        spring_pair=spring_pair,
        spring_weight=(0.5 * (w[spring_pair[:, 0]] + w[spring_pair[:, 1]])).astype(np.float32),
        spring_kind=np.tile(kinds, L),
    )


def generate(preset: str | Preset = "broadleaf", seed: int = 0, *, height: float | None = None,
             leaf_length: float | None = None, leaf_grid: tuple[int, int] = (3, 4),
             leaf_count: int | None = None, name: str | None = None) -> TreeTemplate:
    """Generate one tree template. Same arguments -> byte-identical arrays."""
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f"unknown tree preset {preset!r}; choose one of {sorted(PRESETS)}")
        preset = PRESETS[preset]
    nu, nv = leaf_grid
    if nu < 2 or nv < 2:
        raise ValueError(f"leaf_grid must be at least 2 x 2, got {nu} x {nv}")
    if height is not None:
        preset = replace(preset, height=height)
    seq = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x7EE5])
    branch_seq, leaf_seq = seq.spawn(2)
    builder = _Builder(preset, np.random.default_rng(branch_seq))
    trunk_length = preset.height + builder.u(preset.height_v)
    builder.grow(0, np.zeros(3), np.eye(3), trunk_length, trunk_length * preset.ratio, -1, trunk_length)
    verts, tris, polys, vb, vw = _branch_mesh(builder)
    leaves = _leaves(builder, np.random.default_rng(leaf_seq), leaf_count or preset.leaf_count,
                     leaf_length or preset.leaf_length, nu, nv)
    template = TreeTemplate(
        name=name or preset.name,
        branch_vertex_rest=verts, branch_triangles=tris, branch_polygon_count=polys,
        branch_vertex_bones=vb, branch_vertex_weights=vw,
        bone_head=np.array(builder.bone_head, np.float32), bone_tail=np.array(builder.bone_tail, np.float32),
        bone_parent=np.array(builder.bone_parent, np.int32),
        **leaves,
    )
    template.check()
    return template
