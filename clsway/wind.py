"""Controllable wind (SPEC §6): the paths an artist draws, the wind particles that stream along
them, and their collisions with the voxel particles (large sway).

A path interpolates its control points with a centripetal Catmull-Rom spline (Yuksel et al.
2011: knot spacing |P_i+1 - P_i|^0.5, which neither cusps nor loops within a segment, unlike the
uniform one) or joins them with straight segments. Kernels do not evaluate the spline: they read
a table of positions and unit tangents at uniform arc-length spacing (``WindPath.table``), so a
wind particle that carries its arc length s finds its place and direction by one lookup.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import ops

SAMPLES_PER_SEGMENT = 64


class PathError(ValueError):
    """A wind path that cannot be used (too few points, zero length, not finite)."""


def _catmull_rom_segment(p0, p1, p2, p3, t, alpha):
    """Barry-Goldman pyramidal form of one Catmull-Rom segment, t in [0,1] (array)."""
    def knot(ti, a, b):
        return ti + max(float(np.linalg.norm(b - a)) ** alpha, 1e-12)

    t0 = 0.0
    t1 = knot(t0, p0, p1)
    t2 = knot(t1, p1, p2)
    t3 = knot(t2, p2, p3)
    u = (t1 + (t2 - t1) * t)[:, None]
    a1 = (t1 - u) / (t1 - t0) * p0 + (u - t0) / (t1 - t0) * p1
    a2 = (t2 - u) / (t2 - t1) * p1 + (u - t1) / (t2 - t1) * p2
    a3 = (t3 - u) / (t3 - t2) * p2 + (u - t2) / (t3 - t2) * p3
    b1 = (t2 - u) / (t2 - t0) * a1 + (u - t0) / (t2 - t0) * a2
    b2 = (t3 - u) / (t3 - t1) * a2 + (u - t1) / (t3 - t1) * a3
    return (t2 - u) / (t2 - t1) * b1 + (u - t1) / (t2 - t1) * b2


@dataclass
class WindPath:
    """A drawn wind path through ``points`` (N,3) m; ``kind`` is ``"catmull-rom"`` or ``"linear"``."""

    points: np.ndarray
    kind: str = "catmull-rom"

    def __post_init__(self):
        p = np.asarray(self.points, np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise PathError(f"a wind path needs points of 3 coordinates, got shape {p.shape}")
        if len(p) < 2:
            raise PathError(f"a wind path needs at least 2 points, got {len(p)}")
        if not np.all(np.isfinite(p)):
            raise PathError("a wind path's points must be finite")
        if self.kind not in ("catmull-rom", "linear"):
            raise PathError(f"wind path kind must be 'catmull-rom' or 'linear', got {self.kind!r}")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]  # repeated points carry no direction
        if len(p) < 2:
            raise PathError("a wind path has zero length: all its points coincide")
        self.points = p
        self._dense = self._sample()
        steps = np.linalg.norm(np.diff(self._dense, axis=0), axis=1)
        self._arc = np.concatenate([[0.0], np.cumsum(steps)])

    def _sample(self) -> np.ndarray:
        p = self.points
        if self.kind == "linear" or len(p) == 2:
            t = np.linspace(0, 1, SAMPLES_PER_SEGMENT + 1)[:-1]
            parts = [p[i] + (p[i + 1] - p[i]) * t[:, None] for i in range(len(p) - 1)]
            return np.concatenate(parts + [p[-1:]])
        ext = np.concatenate([[2 * p[0] - p[1]], p, [2 * p[-1] - p[-2]]])  # reflected end points
        t = np.linspace(0, 1, SAMPLES_PER_SEGMENT + 1)[:-1]
        parts = [_catmull_rom_segment(ext[i], ext[i + 1], ext[i + 2], ext[i + 3], t, 0.5) for i in range(len(p) - 1)]
        return np.concatenate(parts + [p[-1:]])

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return float(self._arc[-1])

    def position(self, s) -> np.ndarray:
        """(n,3) points at arc lengths s (m), clamped to [0, length]."""
        s = np.clip(np.atleast_1d(np.asarray(s, np.float64)), 0.0, self.length)
        return np.stack([np.interp(s, self._arc, self._dense[:, k]) for k in range(3)], 1)

    def tangent(self, s) -> np.ndarray:
        """(n,3) unit tangents at arc lengths s (m), by central differences on the dense samples."""
        s = np.clip(np.atleast_1d(np.asarray(s, np.float64)), 0.0, self.length)
        ds = max(self.length / (len(self._dense) - 1), 1e-9)
        d = self.position(np.minimum(s + ds, self.length)) - self.position(np.maximum(s - ds, 0.0))
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def table(self, spacing: float) -> tuple[np.ndarray, np.ndarray, float]:
        """What the kernels read: positions (M,3) and unit tangents (M,3) float32 every ``spacing``
        metres of arc from the start (the last entry at the end), and the spacing actually used."""
        if not spacing > 0:
            raise PathError(f"table spacing must be > 0, got {spacing}")
        n = max(int(np.ceil(self.length / spacing)), 1)
        s = np.linspace(0.0, self.length, n + 1)
        return self.position(s).astype(np.float32), self.tangent(s).astype(np.float32), float(self.length / n)

    def closest(self, x) -> np.ndarray:
        """Arc length (n,) of the point of the path nearest to each of the points x (n,3)."""
        x = np.atleast_2d(np.asarray(x, np.float64))
        d = np.linalg.norm(x[:, None, :] - self._dense[None, :, :], axis=2)
        return self._arc[np.argmin(d, axis=1)]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned extent of the curve itself (not only of its control points)."""
        return self._dense.min(0), self._dense.max(0)


def collision_space(path: WindPath, a: float, b: float, tallest_box: float, literal: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eq. 6: the spline's extent widened by extent/a in x and z and by b * H_b in y
    (H_b: the tallest tree box inside the space). Returns (min, max) (3,) m.

    [beyond] x and z are both widened by the larger of the two horizontal extents / a: read
    literally, eq. 6 gives a straight path along x a space of zero depth in z, which no wind
    particle that drifts sideways could hit anything in."""
    if not a > 0:
        raise PathError(f"collision space: a must be > 0, got {a}")
    if b < 0 or tallest_box < 0:
        raise PathError(f"collision space: b and H_b must be >= 0, got {b}, {tallest_box}")
    lo, hi = path.bounds
    extent = hi - lo
    if literal:  # fidelity "paper": each of x and z by its own extent
        grow = np.array([extent[0] / a, b * tallest_box, extent[2] / a])
    else:
        horizontal = max(extent[0], extent[2]) / a
        grow = np.array([horizontal, b * tallest_box, horizontal])
    return lo - grow, hi + grow


# The wind field: pool layout, collision spaces and device state ------------------------------

FORCE_QUANTUM = 65536.0  # kernels/collide.cl: F_big is summed in integer steps of 1/65536 m/s^2
BLOCK_SHIFT = 2          # kernels/collide.cl: occupancy blocks of 4x4x4 cells
TABLE_SPACING = 0.1      # m of arc between path table entries


@dataclass
class Segment:
    """One (wind, stage) ring of the pool: batch b of the stage lives in slots
    offset + (b mod batches) * batch_size + [0, batch_size)."""
    wind: int
    stage: int
    offset: int        # first slot
    batches: int       # batches the ring holds
    batch_size: int    # births per batch (stage 1: births a frame; stage k: batch of stage k-1 x children)
    children: int      # stage k > 1: children per parent
    delay: int         # steps from the wind's first birth to the stage's first birth
    life: int          # lifetime (steps)
    decay: float       # m/s^2
    cos_cone: float
    follow: bool       # directions in the path's frame (every stage, improved) or in world space

    @property
    def slots(self) -> int:
        return self.batches * self.batch_size


@dataclass
class WindPlan:
    """Everything about the winds that never changes during a run (host side)."""
    paths: list[WindPath]
    segments: list[Segment]
    first_step: list[int]       # (W,) wind step of each wind's first birth
    warmup_steps: int           # wind steps before the simulation's first step (wind step = step + this)
    substeps: int               # steps between two batches of one stage (one frame)
    slot_count: int
    needed: list[int]           # (W,) slots each wind's emission needs in steady state
    path_start: np.ndarray      # (W+1,) int32
    path_spacing: np.ndarray    # (W,) float32 m
    path_pos: np.ndarray        # (M,3) float32 m
    path_tangent: np.ndarray    # (M,3) float32
    space_lo: np.ndarray        # (W,3) float32 m
    space_hi: np.ndarray        # (W,3) float32 m
    space_edge: np.ndarray      # (W,) float32 m
    space_dims: np.ndarray      # (W,3) int32
    space_cell_start: np.ndarray  # (W+1,) int32
    space_block_dims: np.ndarray  # (W,3) int32 occupancy blocks (4x4x4 cells) along x, y, z
    space_block_start: np.ndarray  # (W+1,) int32
    radius: np.ndarray          # (W,) float32 m
    coupling: np.ndarray        # (W,) float32 1/s

    @property
    def cell_count(self) -> int:
        return int(self.space_cell_start[-1])

    def births(self, step: int):
        """The (segment index, batch) pairs born at ``step``."""
        out = []
        for k, seg in enumerate(self.segments):
            since = step - self.first_step[seg.wind] - seg.delay
            if since >= 0 and since % self.substeps == 0:
                out.append((k, since // self.substeps))
        return out


MAX_CELLS = 1 << 25
SWAY_MARGIN = 3.0  # m: voxel particles further than this from their rest box are simply not hit


def plan_winds(winds, dt: float, substeps: int, preroll_steps: int, tree_lo: np.ndarray, tree_hi: np.ndarray,
               tree_h: np.ndarray, origin: str = "<python scene>", paper: bool = False) -> WindPlan:
    """Lay out the pool and the collision spaces of ``winds`` (``WindSpec`` list). tree_lo/hi:
    (T,3) world boxes of the trees; tree_h: (T,) their voxel edges (m). ``paper``: fidelity
    "paper" (later stages fly straight; eq. 6 as written)."""
    from .scene import SceneError  # scene imports this module
    paths, segments, starts, needed = [], [], [], []
    offset, warmup = 0, 0
    for w, spec in enumerate(winds):
        paths.append(WindPath(np.asarray(spec.points, np.float64), spec.kind))
        rings, delay, batch = [], 0, 0
        for k, stage in enumerate(spec.stages):
            if k:
                delay += max(1, round(stage.split_age / dt))
                batch *= stage.births
            else:
                batch = stage.births
            life = max(1, round(stage.lifetime / dt))
            # +1: batch b + batches is born in the step where batch b dies (births come first)
            rings.append((k, batch, stage, delay, life, math.ceil(life / substeps) + 1))
        need = sum(b * n for _, b, _, _, _, n in rings)
        needed.append(need)
        if spec.start_frame is None:  # blowing long before: the pool is in steady state at the start
            warmup = max(warmup, max(delay + life for _, _, _, delay, life, _ in rings))
            starts.append(None)
        else:
            starts.append(preroll_steps + spec.start_frame * substeps)
        scale = min(1.0, spec.capacity / need) if spec.capacity else 1.0
        for k, batch, stage, delay, life, batches in rings:
            kept = max(1, int(batches * scale)) if scale < 1 else batches
            segments.append(Segment(w, k, offset, kept, batch, stage.births if k else 1, delay, life,
                                    float(stage.decay), math.cos(math.radians(stage.cone)), follow=not (paper and k > 0)))
            offset += kept * batch
    tables = [p.table(TABLE_SPACING) for p in paths]
    lo, hi, edge, dims, cells = [], [], [], [], [0]
    r_tree = 0.5 * float(np.max(tree_h)) if len(tree_h) else 0.0
    for w, (spec, path) in enumerate(zip(winds, paths)):
        # eq. 6: H_b is the tallest tree box whose footprint meets the x/z-widened space
        x_lo, x_hi = collision_space(path, spec.a, 0.0, 0.0, literal=paper)
        meets = ((tree_hi[:, 0] >= x_lo[0]) & (tree_lo[:, 0] <= x_hi[0]) &
                 (tree_hi[:, 2] >= x_lo[2]) & (tree_lo[:, 2] <= x_hi[2]))
        tallest = float(np.max(tree_hi[meets, 1] - tree_lo[meets, 1])) if meets.any() else 0.0
        s_lo, s_hi = collision_space(path, spec.a, spec.b, tallest, literal=paper)
        e = 1.001 * (spec.radius + r_tree)  # every hit within the 3x3x3 cells around a particle
        if len(tree_lo):
            # Cells only where a hit can happen: the space clipped to the trees' boxes (plus the
            # reach and SWAY_MARGIN for particles displaced from rest). Nothing changes but the cost.
            margin = e + SWAY_MARGIN
            s_lo = np.maximum(s_lo, tree_lo.min(0) - margin)
            s_hi = np.maximum(np.minimum(s_hi, tree_hi.max(0) + margin), s_lo)
        n = np.maximum(np.ceil((s_hi - s_lo) / e), 1).astype(np.int64)
        if int(np.prod(n)) > MAX_CELLS:
            where = f"wind[{w}]"
            raise SceneError(f"{origin}: {where}.radius: the collision space ({', '.join(f'{x:.0f}' for x in s_hi - s_lo)} m) "
                             f"would need {int(np.prod(n)):,} cells of {e:.3g} m (limit {MAX_CELLS:,}); "
                             "raise the radius or raise a (a narrower space)")
        lo.append(s_lo)
        hi.append(s_lo + n * e)
        edge.append(e)
        dims.append(n)
        cells.append(cells[-1] + int(np.prod(n)))
    first = [0 if start is None else max(warmup + int(start), 0) for start in starts]
    f32, i32 = np.float32, np.int32
    return WindPlan(
        paths=paths, segments=segments, first_step=first, warmup_steps=warmup, substeps=substeps, slot_count=offset, needed=needed,
        path_start=np.array([0] + list(np.cumsum([len(t[0]) for t in tables])), i32),
        path_spacing=np.array([t[2] for t in tables], f32),
        path_pos=np.concatenate([t[0] for t in tables]).astype(f32) if tables else np.zeros((0, 3), f32),
        path_tangent=np.concatenate([t[1] for t in tables]).astype(f32) if tables else np.zeros((0, 3), f32),
        space_lo=np.array(lo, f32).reshape(-1, 3), space_hi=np.array(hi, f32).reshape(-1, 3),
        space_edge=np.array(edge, f32), space_dims=np.array(dims, i32).reshape(-1, 3),
        space_cell_start=np.array(cells, i32),
        space_block_dims=(((np.array(dims, np.int64).reshape(-1, 3) - 1) >> BLOCK_SHIFT) + 1).astype(i32),
        space_block_start=np.array([0] + list(np.cumsum([int(np.prod(((np.array(n) - 1) >> BLOCK_SHIFT) + 1)) for n in dims])), i32),
        radius=np.array([w.radius for w in winds], f32), coupling=np.array([w.coupling for w in winds], f32))


def gust_factor(t: np.ndarray, gust: float, period: float, seed: int, wind: int) -> np.ndarray:
    """The speed multiplier of stage-1 births at times t (s): 1 + gust * s(t), with s a sum of 24
    sinusoids, frequencies log-spaced over [1/(4 period), 4/period], amplitudes falling as 1/f
    (power as 1/f^2), random phases from (seed, wind), unit RMS; clipped at 0.1. A pure
    function of time: split ranges and resumed runs see the same gusts."""
    t = np.asarray(t, np.float64)
    if gust <= 0:
        return np.ones_like(t)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x6775, int(wind)])
    f = np.geomspace(0.25 / period, 4.0 / period, 24)
    amp = 1.0 / f
    amp *= np.sqrt(2.0 / np.sum(amp ** 2))  # unit RMS
    phase = rng.uniform(0, 2 * np.pi, len(f))
    signal = np.sum(amp[:, None] * np.sin(2 * np.pi * f[:, None] * t.ravel()[None, :] + phase[:, None]), axis=0)
    return np.maximum(1.0 + gust * signal.reshape(t.shape), 0.1)


class WindField:
    """The winds of a scene on the device: ``emit_and_advance(step)`` (births, splits, motion,
    ageing, deaths) then ``collide(...)`` (binning and the F_big gather), once per step."""

    def __init__(self, rt, plan: WindPlan, winds, seed: int, dt: float):
        self.rt, self.plan, self.specs, self.seed, self.dt = rt, plan, winds, int(seed), float(dt)
        p, N = plan, plan.slot_count
        self.slot_segment = np.concatenate([np.full(s.slots, k, np.int32) for k, s in enumerate(p.segments)])
        self.slot_wind = np.array([s.wind for s in p.segments], np.int32)[self.slot_segment]
        self.slot_stage = np.array([s.stage for s in p.segments], np.int32)[self.slot_segment]
        model = {
            "segment_wind": np.array([s.wind for s in p.segments], np.int32),
            "segment_stage": np.array([s.stage for s in p.segments], np.int32),
            "segment_decay": np.array([s.decay for s in p.segments], np.float32),
            "segment_life": np.array([s.life for s in p.segments], np.int32),
            "segment_follow": np.array([int(s.follow) for s in p.segments], np.int32),
            "slot_segment": self.slot_segment, "slot_wind": self.slot_wind,
            "path_start": p.path_start, "path_spacing": p.path_spacing, "path_pos": p.path_pos,
            "path_tangent": p.path_tangent, "space_lo": p.space_lo,
            "space_inv_edge": (1.0 / p.space_edge).astype(np.float32), "space_dims": p.space_dims,
            "space_cell_start": p.space_cell_start, "space_block_dims": p.space_block_dims,
            "space_block_start": p.space_block_start, "radius": p.radius, "coupling": p.coupling,
        }
        self.model = model
        self.dev = {k: rt.to_device(v) for k, v in model.items()}
        self.birth = rt.to_device(np.full(max(N, 1), -1, np.int32))
        self.pos, self.dir, self.vel = rt.zeros(N * 12), rt.zeros(N * 12), rt.zeros(N * 12)
        self.speed0, self.arc = rt.zeros(N * 4), rt.zeros(N * 4)
        self.unborn = rt.zeros(len(p.segments) * 8)
        C = p.cell_count
        self.block_size = max(256, math.ceil(math.sqrt(C)))
        self.blocks = math.ceil(C / self.block_size)
        self.cell = rt.empty(N * 4)
        self.cell_count = rt.zeros(C * 4)
        self.block_count = int(p.space_block_start[-1])
        self.block_occupied = rt.zeros(self.block_count * 4)
        self.block_sum = rt.empty(self.blocks * 4)
        self.cell_start = rt.empty((C + 1) * 4)
        self.cell_entry = rt.empty(N * 4)

    def warm_up(self) -> None:
        """Run the wind alone (no trees) up to the simulation's first step."""
        for step in range(-self.plan.warmup_steps, 0):
            self.emit_and_advance(step)

    def emit_batches(self, step: int) -> list[tuple]:
        """The scalar arguments of every wind_emit launch of wind step ``step`` (count .. width)."""
        p, out = self.plan, []
        for k, batch in p.births(step):
            seg = p.segments[k]
            spec = self.specs[seg.wind]
            slot_base = seg.offset + (batch % seg.batches) * seg.batch_size
            parent_base, parent_birth = 0, -1
            if seg.stage:
                parent = p.segments[k - 1]
                parent_base = parent.offset + (batch % parent.batches) * parent.batch_size
                parent_birth = step - (seg.delay - parent.delay)
            gust = 1.0
            if seg.stage == 0 and spec.gust > 0:  # later stages inherit their parent's speed
                gust = float(gust_factor(np.array(step * self.dt), spec.gust, spec.gust_period, self.seed, seg.wind))
            out.append((seg.batch_size, self.seed, k, (batch * seg.batch_size) & 0xFFFFFFFF, step, slot_base,
                        parent_base, seg.children, parent_birth, self.dt, spec.speed * gust, spec.speed_jitter * gust,
                        seg.cos_cone, spec.width if seg.stage == 0 else 0.0))
        return out

    def emit_and_advance(self, step: int) -> None:
        """Births, splits, motion, ageing and deaths of simulation step ``step``."""
        rt, d, p = self.rt, self.dev, self.plan
        step += p.warmup_steps
        for args in self.emit_batches(step):
            ops.wind_emit(rt, *args, d["segment_wind"], d["segment_stage"], d["segment_decay"], d["segment_follow"],
                          d["path_start"],
                          d["path_spacing"], d["path_pos"], d["path_tangent"], self.birth, self.pos, self.dir,
                          self.speed0, self.arc, self.unborn)
        ops.wind_advance(rt, p.slot_count, step, self.dt, d["segment_wind"], d["segment_decay"],
                         d["segment_life"], d["segment_follow"], d["slot_segment"], d["path_start"], d["path_spacing"], d["path_tangent"],
                         self.birth, self.pos, self.dir, self.speed0, self.arc, self.vel)

    def collide(self, particle_count, particle_tree, tree_h, particle_pos, particle_vel, force_big, mark=None) -> None:
        """Bin the live wind particles, then gather F_big for every voxel particle; ``mark(stage)``
        (optional) is called after each part (stage timing)."""
        rt, d, p = self.rt, self.dev, self.plan
        N, C = p.slot_count, p.cell_count
        rt.fill_zero(self.block_occupied, self.block_count * 4)
        ops.collide_count(rt, N, d["slot_wind"], d["space_lo"], d["space_inv_edge"], d["space_dims"],
                          d["space_cell_start"], d["space_block_dims"], d["space_block_start"], self.birth, self.pos,
                          self.cell, self.cell_count, self.block_occupied)
        ops.collide_scan_blocks(rt, self.blocks, C, self.block_size, self.cell_count, self.block_sum)
        ops.collide_scan_cells(rt, self.blocks, C, self.block_size, self.cell_count, self.block_sum, self.cell_start)
        ops.collide_scatter(rt, N, self.cell, self.cell_start, self.cell_count, self.cell_entry)
        if mark:
            mark("collide_bin")
        ops.collide_gather(rt, particle_count, len(self.specs), d["space_lo"], d["space_inv_edge"], d["space_dims"],
                           d["space_cell_start"], d["radius"], d["coupling"], d["space_block_dims"],
                           d["space_block_start"], self.block_occupied, self.cell_start, self.cell_entry,
                           self.pos, self.vel, particle_tree, tree_h, particle_pos, particle_vel, force_big)
        if mark:
            mark("collide_gather")

    def state(self) -> dict:
        """Host copies of the pool's state buffers (tests, checkpoints)."""
        rt, N = self.rt, self.plan.slot_count
        return {"birth": rt.to_host(self.birth, (max(N, 1),), np.int32)[:N], "pos": rt.to_host(self.pos, (N, 3), np.float32),
                "dir": rt.to_host(self.dir, (N, 3), np.float32), "speed0": rt.to_host(self.speed0, (N,), np.float32),
                "arc": rt.to_host(self.arc, (N,), np.float32), "vel": rt.to_host(self.vel, (N, 3), np.float32),
                "unborn": rt.to_host(self.unborn, (len(self.plan.segments) * 2,), np.int32)}

    def snapshot(self) -> dict:
        """Live wind particles, slot order: positions (W,3) m, stage (W,) int32 (1-based), speed (W,)
        m/s, wind (W,) int32; and per-segment drop counts since the start."""
        rt, N = self.rt, self.plan.slot_count  # only what a frame hands out: not dir, speed0, arc
        alive = rt.to_host(self.birth, (max(N, 1),), np.int32)[:N] >= 0
        pos, vel = rt.to_host(self.pos, (N, 3), np.float32), rt.to_host(self.vel, (N, 3), np.float32)
        unborn = rt.to_host(self.unborn, (len(self.plan.segments) * 2,), np.int32)
        return {"positions": pos[alive], "stage": self.slot_stage[alive] + 1, "wind": self.slot_wind[alive],
                "speed": np.linalg.norm(vel[alive], axis=1).astype(np.float32),
                "dropped": int(unborn[0::2].sum()), "orphaned": int(unborn[1::2].sum())}
