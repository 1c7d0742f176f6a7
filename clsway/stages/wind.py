"""Controllable wind (paper section 4): the pool of wind particles that stream along the drawn
paths, and the launches of kernels/wind.cl (births, splits, motion, ageing, deaths).

The pool is planned on the host once (:func:`plan_winds`): one ring of slots per (wind, stage),
sized to the steady state, and one collision space per wind (eq. 6, :mod:`clsway.path`) cut
into cells for the collide stage. Each step the plan says which batches are born
(:meth:`WindPlan.births`); the kernels do the rest on the device. Wind particles are never
deflected by trees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError
from ..fields import Scalar
from ..path import WindPath, collision_space
from .collide import scan_layout
from ..indexing import start_offsets

TABLE_SPACING = 0.1      # m of arc between path table entries

_int = lambda doc: Scalar(np.int32, "", doc)
LAUNCH_ARGS = {
    "wind_emit": {
        "wind_step": Scalar(np.int32, "steps", "the wind's step count (the simulation's plus the warm-up)"),
        "emit_segment": _int("segment of the batch"),
        "emit_serial_base": Scalar(np.uint32, "", "birth serial of the batch's first particle (random stream)"),
        "emit_slot_base": _int("first slot of the batch"),
        "emit_parent_base": _int("stage k > 1: first slot of the parents' batch"),
        "emit_children": _int("stage k > 1: children per parent"),
        "emit_parent_birth": _int("stage k > 1: the wind step the parents were born at"),
        "emit_speed": Scalar(np.float32, "m/s", "stage 1: birth speed"),
        "emit_gust": Scalar(np.float32, "", "stage 1: the gust factor of the batch (later stages: their parent's)"),
        "emit_speed_jitter": Scalar(np.float32, "m/s", "stage 1: random addition to it, at most"),
        "emit_cos_cone": Scalar(np.float32, "", "cosine of the stage's cone half-angle"),
        "emit_width": Scalar(np.float32, "m", "stage 1: diameter of the birth disc"),
    },
    "wind_advance": {"wind_step": Scalar(np.int32, "steps", "the wind's step count")},
}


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
    winds: list                 # (W,) the WindSpecs
    seed: int                   # scene seed (gusts)
    dt: float                   # simulation step (s)
    paper: bool                 # fidelity "paper": no birth disc, no gusts, later stages fly straight, eq. 6 as written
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
    radius: np.ndarray          # (W,) float32 m
    coupling: np.ndarray        # (W,) float32 1/s
    drag: np.ndarray            # (W,) float32 s^2/m^2: a hit weighs |v|^2 x this (improved: DRAG_REFERENCE_SPEED^-2), or 1 (0: paper)

    @property
    def cell_count(self) -> int:
        return int(self.space_cell_start[-1])

    @property
    def cell_rows(self) -> int:
        """Rows of cells along x over all winds' spaces (collide_near's work-items)."""
        return int(sum(int(n[1]) * int(n[2]) for n in self.space_dims))

    @property
    def scan_block_size(self) -> int:
        return scan_layout(self.cell_count)[0]

    @property
    def scan_blocks(self) -> int:
        return scan_layout(self.cell_count)[1]

    def dims(self) -> dict:
        return {"paths": len(self.paths), "path_samples": len(self.path_pos), "segments": len(self.segments),
                "wind_slots": self.slot_count, "cells": self.cell_count,
                "cell_rows": self.cell_rows,
                "scan_blocks": self.scan_blocks}

    def model_arrays(self) -> dict[str, np.ndarray]:
        """The Model's wind fields."""
        i32 = np.int32
        slot_segment = np.concatenate([np.full(s.slots, k, i32) for k, s in enumerate(self.segments)]) \
            if self.segments else np.zeros(0, i32)
        return {
            "segment_path": np.array([s.wind for s in self.segments], i32),
            "segment_stage": np.array([s.stage for s in self.segments], i32),
            "segment_decay": np.array([s.decay for s in self.segments], np.float32),
            "segment_life": np.array([s.life for s in self.segments], i32),
            "segment_follow": np.array([int(s.follow) for s in self.segments], i32),
            "wind_segment": slot_segment, "wind_path": self.slot_wind(),
            "path_start": self.path_start, "path_spacing": self.path_spacing, "path_pos": self.path_pos,
            "path_tangent": self.path_tangent, "path_radius": self.radius, "path_coupling": self.coupling,
            "path_drag": self.drag,
            "space_lo": self.space_lo, "space_inv_edge": (1.0 / self.space_edge).astype(np.float32),
            "space_dims": self.space_dims, "space_cell_start": self.space_cell_start,
        }

    def slot_stage(self) -> np.ndarray:
        """(N,) int32 stage (0-based) of every slot."""
        return np.concatenate([np.full(s.slots, s.stage, np.int32) for s in self.segments]) \
            if self.segments else np.zeros(0, np.int32)

    def slot_wind(self) -> np.ndarray:
        """(N,) int32 wind of every slot."""
        return np.concatenate([np.full(s.slots, s.wind, np.int32) for s in self.segments]) \
            if self.segments else np.zeros(0, np.int32)

    def births(self, step: int):
        """The (segment index, batch) pairs born at ``step``."""
        out = []
        for k, seg in enumerate(self.segments):
            since = step - self.first_step[seg.wind] - seg.delay
            if since >= 0 and since % self.substeps == 0:
                out.append((k, since // self.substeps))
        return out


MAX_CELLS = 1 << 25
# Improved fidelity: a hit weighs (|v| / this)^2, so that the push grows as the square of the wind's
# speed, as drag does (with the paper's weight 1 a faster wind hits no harder: its particles stand
# further apart). The default wind's mean birth speed (6 + U(0, 1) m/s): there a hit weighs 1 on
# average and wind.coupling means what it did.
DRAG_REFERENCE_SPEED = 6.5  # m/s
SWAY_MARGIN = 3.0  # m: voxel particles further than this from their rest box are simply not hit


def _rings(spec, dt: float, substeps: int) -> list[tuple]:
    """(stage, batch size, StageSpec, delay, life, batches) of one wind's stages, steps throughout."""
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
    return rings


def _collision_grid(w: int, spec, path: WindPath, tree_lo, tree_hi, r_tree: float, origin: str, paper: bool,
                    clip=None):
    """(lo, edge, dims) of wind w's collision space (eq. 6), cut into cells; ``clip``: (lo, hi)
    boxes of the trees simulated (a tile's), where they are fewer than the forest's."""
    # eq. 6: H_b is the tallest tree box whose footprint meets the x/z-widened space
    x_lo, x_hi = collision_space(path, spec.a, 0.0, 0.0, literal=paper)
    meets = ((tree_hi[:, 0] >= x_lo[0]) & (tree_lo[:, 0] <= x_hi[0]) &
             (tree_hi[:, 2] >= x_lo[2]) & (tree_lo[:, 2] <= x_hi[2]))
    tallest = float(np.max(tree_hi[meets, 1] - tree_lo[meets, 1])) if meets.any() else 0.0
    s_lo, s_hi = collision_space(path, spec.a, spec.b, tallest, literal=paper)
    e = 1.001 * (spec.radius + r_tree)  # every hit within the 3x3x3 cells around a particle
    clip_lo, clip_hi = clip if clip is not None else (tree_lo, tree_hi)
    if len(clip_lo):
        # Cells only where a hit can happen: the space clipped to the trees' boxes (plus the
        # reach and SWAY_MARGIN for particles displaced from rest). Nothing changes but the cost,
        # and a tile's space is its own trees' (the edge and H_b stay the forest's): a hit is an
        # exact distance test within the 3x3x3 cells round a particle, with 0.1% to spare
        # against rounding, and forces sum in fixed point, so no force depends on where the
        # grid starts or ends.
        margin = e + SWAY_MARGIN
        s_lo = np.maximum(s_lo, clip_lo.min(0) - margin)
        s_hi = np.maximum(np.minimum(s_hi, clip_hi.max(0) + margin), s_lo)
    n = np.maximum(np.ceil((s_hi - s_lo) / e), 1).astype(np.int64)
    # Eq. 6 as written gives a straight path along x a space of zero depth in z: there, one cell
    # of depth, centred on the path (the least that keeps the wind able to hit anything).
    flat = (s_hi - s_lo) < e
    s_lo = np.where(flat, 0.5 * (s_lo + s_hi) - 0.5 * e, s_lo)
    if int(np.prod(n)) > MAX_CELLS:
        raise SceneError.at(origin, ("wind", w, "radius"), f"the collision space ({', '.join(f'{x:.0f}' for x in s_hi - s_lo)} m) "
                         f"would need {int(np.prod(n)):,} cells of {e:.3g} m (limit {MAX_CELLS:,}); "
                         "raise the radius, raise a (a narrower space), or simulate the forest in tiles "
                         "(--tile K/N, or --dask with --tiles N: each tile's space covers its own trees)")
    return s_lo, e, n


def plan_winds(winds, dt: float, substeps: int, preroll_steps: int, tree_lo: np.ndarray, tree_hi: np.ndarray,
               tree_h: np.ndarray, origin: str = "<python scene>", paper: bool = False, seed: int = 0,
               clip=None) -> WindPlan:
    """Lay out the pool and the collision spaces of ``winds`` (``WindSpec`` list). tree_lo/hi:
    (T,3) world boxes of the forest's trees; tree_h: (T,) their voxel edges (m). ``paper``:
    fidelity "paper" (later stages fly straight; eq. 6 as written). ``seed``: the scene's
    (gusts). ``clip``: (lo, hi) boxes of the trees simulated, where a tile simulates fewer."""
    paths, segments, starts, needed = [], [], [], []
    offset, warmup = 0, 0
    for w, spec in enumerate(winds):
        paths.append(WindPath(np.asarray(spec.points, np.float64), spec.kind))
        rings = _rings(spec, dt, substeps)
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
    r_tree = 0.5 * float(np.max(tree_h)) if len(tree_h) else 0.0
    grids = [_collision_grid(w, spec, path, tree_lo, tree_hi, r_tree, origin, paper, clip)
             for w, (spec, path) in enumerate(zip(winds, paths))]
    dims = [n for _, _, n in grids]
    first = [0 if start is None else max(warmup + int(start), 0) for start in starts]
    f32, i32 = np.float32, np.int32
    return WindPlan(
        winds=list(winds), seed=int(seed), dt=float(dt), paper=bool(paper), paths=paths, segments=segments, first_step=first,
        warmup_steps=warmup, substeps=substeps, slot_count=offset, needed=needed,
        path_start=start_offsets([len(t[0]) for t in tables]),
        path_spacing=np.array([t[2] for t in tables], f32),
        path_pos=np.concatenate([t[0] for t in tables]).astype(f32) if tables else np.zeros((0, 3), f32),
        path_tangent=np.concatenate([t[1] for t in tables]).astype(f32) if tables else np.zeros((0, 3), f32),
        space_lo=np.array([g[0] for g in grids], f32).reshape(-1, 3),
        space_hi=np.array([lo + n * e for lo, e, n in grids], f32).reshape(-1, 3),
        space_edge=np.array([g[1] for g in grids], f32), space_dims=np.array(dims, i32).reshape(-1, 3),
        space_cell_start=start_offsets([int(np.prod(n)) for n in dims]),
        radius=np.array([w.radius for w in winds], f32), coupling=np.array([w.coupling for w in winds], f32),
        drag=np.full(len(winds), 0.0 if paper else 1.0 / DRAG_REFERENCE_SPEED ** 2, f32))


GUST_BAND = (0.25, 8.0)  # the gust signal's frequencies, in units of 1 / gust_period: up to 0.8 Hz at 10 s (the crowns sway at 0.2-0.6 Hz; faster turbulence is the leaves' flutter)
GUST_TONES = 64


def gust_factor(t: np.ndarray, gust: float, period: float, seed: int, wind: int) -> np.ndarray:
    """The speed multiplier of stage-1 births at times t (s): 1 + gust * s(t), clipped at 0.1,
    with s(t) unit RMS and the von Karman spectrum of wind turbulence, S(f) ~ (1 + (f/f0)^2)^-5/6
    (flat below f0, f^-5/3 above), f0 set so that f S(f), the power per octave, peaks at 1 / period:
    the strongest gusts come about every ``period`` s, and the spectrum carries on, weaker, through
    the crowns' sway (0.2-0.6 Hz) where they swing trees. A sum of GUST_TONES sinusoids at
    log-spaced frequencies over GUST_BAND / period with random phases from (seed, wind): a pure
    function of time, so split ranges and resumed runs see the same gusts, and each wind its own."""
    t = np.asarray(t, np.float64)
    if gust <= 0:
        return np.ones_like(t)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x6775, int(wind)])
    f = np.geomspace(GUST_BAND[0] / period, GUST_BAND[1] / period, GUST_TONES)
    f0 = 1.0 / (period * np.sqrt(1.5))  # where f (1 + (f/f0)^2)^-5/6 peaks: f = sqrt(1.5) f0
    amp = np.sqrt(f * (1.0 + (f / f0) ** 2) ** (-5.0 / 6.0))  # log-spaced tones: power ~ f S(f)
    amp *= np.sqrt(2.0 / np.sum(amp ** 2))  # unit RMS
    phase = rng.uniform(0, 2 * np.pi, len(f))
    signal = np.sum(amp[:, None] * np.sin(2 * np.pi * f[:, None] * t.ravel()[None, :] + phase[:, None]), axis=0)
    return np.maximum(1.0 + gust * signal.reshape(t.shape), 0.1)


def emit_batches(plan: WindPlan, wind_step: int) -> list[dict]:
    """The per-launch arguments of every wind_emit launch at ``wind_step`` (count included)."""
    out = []
    for k, batch in plan.births(wind_step):
        seg = plan.segments[k]
        spec = plan.winds[seg.wind]
        slot_base = seg.offset + (batch % seg.batches) * seg.batch_size
        parent_base, parent_birth = 0, -1
        if seg.stage:
            parent = plan.segments[k - 1]
            parent_base = parent.offset + (batch % parent.batches) * parent.batch_size
            parent_birth = wind_step - (seg.delay - parent.delay)
        gust = 1.0
        if seg.stage == 0 and spec.gust > 0 and not plan.paper:  # later stages inherit their parent's gust
            gust = float(gust_factor(np.array(wind_step * plan.dt), spec.gust, spec.gust_period, plan.seed, seg.wind))
        out.append(dict(count=seg.batch_size, emit_segment=k, emit_serial_base=(batch * seg.batch_size) & 0xFFFFFFFF,
                        wind_step=wind_step, emit_slot_base=slot_base, emit_parent_base=parent_base,
                        emit_children=seg.children, emit_parent_birth=parent_birth, emit_speed=spec.speed,
                        emit_speed_jitter=spec.speed_jitter, emit_gust=gust, emit_cos_cone=seg.cos_cone,
                        emit_width=spec.width if seg.stage == 0 and not plan.paper else 0.0))
    return out


def emit(model, params, state, plan: WindPlan, wind_step: int) -> None:
    """Births and splits of ``wind_step``."""
    for args in emit_batches(plan, wind_step):
        count = args.pop("count")
        model.backend.launch("wind", "wind_emit", count, params, model, state, **args)


def advance(model, params, state, wind_step: int) -> None:
    """Every slot: ageing, death, one step of motion."""
    model.backend.launch("wind", "wind_advance", model.dims["wind_slots"], params, model, state, wind_step=wind_step)


def warm_up(model, params, state, plan: WindPlan, steps: int | None = None) -> None:
    """Run the wind alone (no trees) for its first ``steps`` wind steps (default: up to the
    simulation's first step), so that frame 1 already has a full wind (unless a wind starts
    later)."""
    for wind_step in range(plan.warmup_steps if steps is None else max(steps, 0)):
        emit(model, params, state, plan, wind_step)
        advance(model, params, state, wind_step)


def snapshot(state, plan: WindPlan) -> dict:
    """Live wind particles, slot order: positions (W,3) m, stage (W,) int32 (1-based), speed (W,)
    m/s, wind (W,) int32; and the drop counts since the start (only what a frame hands out)."""
    alive = state.host("wind_birth") >= 0
    pos, vel = state.host("wind_pos"), state.host("wind_vel")
    unborn = state.host("segment_unborn")
    return {"positions": pos[alive], "stage": plan.slot_stage()[alive] + 1, "wind": plan.slot_wind()[alive],
            "speed": np.linalg.norm(vel[alive], axis=1).astype(np.float32),
            "dropped": int(unborn[:, 0].sum()), "orphaned": int(unborn[:, 1].sum())}


def standalone(backend, plan: WindPlan, particles=None, tree_h=None):
    """(model, params, state) of the winds alone, optionally with bare voxel particles
    ``(pos (P,3), vel (P,3), tree (P,))`` of trees with voxel edges ``tree_h``, each tree's
    particles consecutive (``tree`` ascending), in lattice blocks as a forest's: for tools and
    tests that study the wind without trees."""
    from ..model import Model, Params, State, dims
    pos, vel, tree = particles if particles is not None else (np.zeros((0, 3), np.float32),) * 2 + (np.zeros(0, np.int32),)
    tree = np.asarray(tree, np.int32)
    if np.any(np.diff(tree) < 0):
        raise ValueError("standalone: each tree's particles must be consecutive (tree ascending)")
    tree_h = np.zeros(0, np.float32) if tree_h is None else np.asarray(tree_h, np.float32)
    per_tree = np.bincount(tree, minlength=len(tree_h)).astype(np.int64)
    blocks = -(-per_tree // backend.lattice_lanes)
    d = dims(trees=len(tree_h), particles=len(pos), lattice_blocks=int(blocks.sum()), **plan.dims())
    host = plan.model_arrays()
    host.update(tree_h=tree_h, tree_particle_radius=0.5 * tree_h, particle_tree=tree,
                tree_particle_start=start_offsets(per_tree),
                tree_lattice_block_start=start_offsets(blocks),
                lattice_block_tree=np.repeat(np.arange(len(tree_h)), blocks).astype(np.int32))
    model = Model.allocate(backend, d, host)
    state = State.allocate(backend, d, {"wind_birth": -np.ones(plan.slot_count, np.int32),
                                        "particle_pos": np.asarray(pos, np.float32),
                                        "particle_vel": np.asarray(vel, np.float32)})
    params = Params(dt=plan.dt, seed=int(plan.seed) & 0xFFFFFFFF, cell_total=plan.cell_count,
                    scan_block_size=plan.scan_block_size, path_count=len(plan.paths))
    return model, params, state
