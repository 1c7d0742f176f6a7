"""The simulation: a Model (what never changes, uploaded once) and a State (what changes every
step), both on the OpenCL device; :meth:`Simulation.step` reads top to bottom like SPEC §7.

Layout: every entity (voxel particle, bone, branch vertex, leaf, leaf vertex) has forest-wide
arrays, tree after tree. What trees of one template share (neighbour tables, springs, skin
weights, registrations) is stored once per template (``template_*`` arrays, concatenated over
templates); a kernel finds an element's template entry through ``tree_*_start`` and
``tree_template_*_start`` (see ``template_index`` in kernels/common.h).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import ops
from .forest import Forest, build_forest
from .lattice import Lattice, build_lattice, gust_grid
from .noise import NoiseBank, design
from .runtime import DeviceError, Runtime, get_runtime
from .scene import Scene
from .topology import Frame, Topology
from .wind import WindField, plan_winds


class SimulationError(RuntimeError):
    """The run went bad (NaN, inf or a runaway speed); names the frame, the stage and the tree."""


def _starts(sizes) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)


@dataclass
class Entity:
    """Where one kind of element sits: per tree in the forest arrays, per template in the shared ones."""
    tree_start: np.ndarray           # (T+1,) int32 first element of each tree in the forest arrays
    tree_template_start: np.ndarray  # (T,) int32 first element of the tree's template in template arrays
    element_tree: np.ndarray         # (N,) int32 tree of each element

    @property
    def count(self) -> int:
        return int(self.tree_start[-1])


def _entity(forest: Forest, template_sizes: list[int]) -> Entity:
    template_start = _starts(template_sizes)
    sizes = [template_sizes[k] for k in forest.tree_template]
    tree_start = _starts(sizes)
    return Entity(tree_start, template_start[forest.tree_template].astype(np.int32),
                  np.repeat(np.arange(forest.tree_count, dtype=np.int32), sizes))


def _concat_csr(starts: list[np.ndarray]) -> np.ndarray:
    """Join per-template CSR start arrays into one over the concatenated element arrays."""
    base = _starts([a[-1] for a in starts])
    return np.concatenate([a[:-1] + base[k] for k, a in enumerate(starts)] + [base[-1:]]).astype(np.int32)


def _vertex_springs(template) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex CSR of a template's leaf springs, each spring seen from both ends (gathers need
    no atomics): start (Nt+1,), other (E,), weight (E,). Rest lengths are not stored: the kernel
    measures them on the world rest pose."""
    pairs = template.spring_pair.astype(np.int64)
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(owner, kind="stable")
    weight = np.tile(template.spring_weight, 2)[order]
    start = _starts(np.bincount(owner, minlength=len(template.leaf_vertex_rest)))
    return start, other[order].astype(np.int32), weight.astype(np.float32)


def leaf_substeps(template, spec, dt: float, springs=None) -> int:
    """Leaf substeps that keep every leaf spring, damper and tie stable: omega_max * dt_leaf <= 1
    (Gershgorin bound on the stiffness: twice a vertex's summed k) and summed D * dt_leaf <= 0.5.
    ``springs``: the template's ``_vertex_springs`` when already built."""
    start, _, weight = springs if springs is not None else _vertex_springs(template)
    k = spec.stiffness * (spec.k_tip + (spec.k_petiole - spec.k_tip) * weight)
    d = spec.damping * (spec.d_tip + (spec.d_petiole - spec.d_tip) * weight)
    owner = np.repeat(np.arange(len(start) - 1), np.diff(start))
    k_sum = np.bincount(owner, k, minlength=len(start) - 1)
    d_sum = np.bincount(owner, d, minlength=len(start) - 1)
    k_sum += spec.tie * spec.stiffness * spec.k_petiole * template.leaf_vertex_petiole
    d_sum += spec.damping * spec.d_petiole * template.leaf_vertex_petiole
    omega = math.sqrt(2.0 * float(k_sum.max(initial=0.0)))
    return max(1, math.ceil(omega * dt), math.ceil(2.0 * float(d_sum.max(initial=0.0)) * dt))


class Simulation:
    """``Simulation(scene, device=None)``; ``for frame in sim.run(frames): ...``."""

    def __init__(self, scene: Scene, device=None):
        t0 = time.perf_counter()
        self.scene = scene.validate()
        self.paper = scene.scene.fidelity == "paper"
        self.rt: Runtime = get_runtime(device)
        self.forest: Forest = build_forest(scene)
        t1 = time.perf_counter()
        self.lattices: list[Lattice] = [build_lattice(t, scene.lattice.voxel_size, scene.lattice.shell, scene.lattice.fill)
                                        for t in self.forest.templates]
        t2 = time.perf_counter()
        self.tree_scale = self.forest.tree_scale.astype(np.float32)
        self.tree_h = np.array([self.lattices[k].h for k in self.forest.tree_template], np.float32) * self.tree_scale
        self.tree_box = self._tree_boxes()  # (lo, hi) (T,3) world boxes of the lattices
        self.wind_plan = None
        if scene.wind:
            self.wind_plan = plan_winds(scene.wind, scene.dt, scene.time.substeps, round(scene.time.preroll / scene.dt),
                                        *self.tree_box, self.tree_h, str(scene.source) if scene.source else "<python scene>",
                                        paper=self.paper)
        self.memory_estimate = self._check_memory()
        self._build_model()
        self._build_state()
        self.topology = self._build_topology()
        t3 = time.perf_counter()
        self.stats = self._build_stats()
        self.stats["build_seconds"] = {"trees": round(t1 - t0, 3), "lattices": round(t2 - t1, 3),
                                       "upload": round(t3 - t2, 3), "total": round(t3 - t0, 3)}
        self.step_count = 0
        self.frame_time = 0  # the frame number the state is at
        self.stage_seconds: dict[str, float] | None = None  # set to {} to time each stage (clsway bench)

    # Model: never changes ---------------------------------------------------------------
    def _build_model(self) -> None:
        f, rt, tpl, lat = self.forest, self.rt, self.forest.templates, self.lattices
        self.particles = _entity(f, [la.particle_count for la in lat])
        self.bones = _entity(f, [t.bone_count for t in tpl])
        self.branch_vertices = _entity(f, [len(t.branch_vertex_rest) for t in tpl])
        self.leaves = _entity(f, [t.leaf_count for t in tpl])
        self.leaf_vertices = _entity(f, [len(t.leaf_vertex_rest) for t in tpl])
        self.particle_count = self.particles.count
        self.leaf_vertex_count = self.leaf_vertices.count
        self.branch_vertex_count = self.branch_vertices.count
        d = {}
        d["transform"] = f.tree_transform
        d["tree_scale"], d["tree_h"] = self.tree_scale, self.tree_h
        for name in ("particles", "bones", "branch_vertices", "leaves", "leaf_vertices"):
            e = getattr(self, name)
            d[f"{name}.tree"], d[f"{name}.start"] = e.element_tree, e.tree_start
            d[f"{name}.template_start"] = e.tree_template_start
        cat = lambda arrays, dtype: np.ascontiguousarray(np.concatenate(arrays), dtype=dtype)
        d["neighbors"] = cat([la.particle_neighbors for la in lat], np.int32)
        self.gust_on = self.scene.noise.gust_amplitude > 0
        if self.gust_on:
            grids = [gust_grid(la, self.scene.noise.gust_size) for la in lat]
            self.gusts = _entity(f, [g[2] for g in grids])
            d["gust_node"] = cat([g[0] for g in grids], np.int32)
            d["gust_weight"] = cat([g[1] for g in grids], np.float32)
            d["gusts.start"] = self.gusts.tree_start
        else:  # the kernel skips these when gust_amplitude is 0
            d["gust_node"], d["gust_weight"] = np.zeros(1, np.int32), np.zeros(1, np.float32)
            d["gusts.start"] = np.zeros(1, np.int32)
        d["pinned"] = cat([la.particle_pinned for la in lat], np.uint8)
        d["bone_parent"] = cat([t.bone_parent for t in tpl], np.int32)
        d["tip_particle"] = cat([la.bone_tip_particle for la in lat], np.int32)
        d["tip_R"] = cat([la.bone_tip_R for la in lat], np.float32)
        d["skin_bones"] = cat([t.branch_vertex_bones for t in tpl], np.int32)
        d["skin_weights"] = cat([t.branch_vertex_weights for t in tpl], np.float32)
        d["leaf_vertex_start"] = _concat_csr([t.leaf_vertex_start for t in tpl])
        d["leaf_bone"] = cat([t.leaf_bone for t in tpl], np.int32)
        d["vertex_particle"] = cat([la.leaf_vertex_particle for la in lat], np.int32)
        d["vertex_R"] = cat([la.leaf_vertex_R for la in lat], np.float32)
        d["vertex_leaf"] = cat([t.leaf_vertex_leaf for t in tpl], np.int32)
        d["vertex_petiole"] = cat([t.leaf_vertex_petiole for t in tpl], np.uint8)
        springs = [_vertex_springs(t) for t in tpl]
        d["spring_start"] = _concat_csr([s[0] for s in springs])
        d["spring_other"] = cat([s[1] for s in springs], np.int32)
        d["spring_weight"] = cat([s[2] for s in springs], np.float32)
        self.model = d  # every static array, on the host first (the references are fed these in tests)
        self.dev = {k: rt.to_device(v) for k, v in d.items()}
        self.leaf_substeps = max(leaf_substeps(t, self.scene.leaves, self.scene.dt, sp) for t, sp in zip(tpl, springs))
        # World rest poses, expanded from the templates on the device.
        self.particle_rest = self._place("particles", [la.particle_rest for la in lat])
        self.branch_rest = self._place("branch_vertices", [t.branch_vertex_rest for t in tpl])
        self.leaf_rest = self._place("leaf_vertices", [t.leaf_vertex_rest for t in tpl])
        self.bone_rest_head = self._place("bones", [t.bone_head for t in tpl])
        self.bone_rest_tail = self._place("bones", [t.bone_tail for t in tpl])

    def _check_memory(self) -> dict:
        """Estimate the device memory the scene needs before allocating any of it, and refuse
        (DeviceError, with the numbers and what to reduce) when it will not fit."""
        f, s = self.forest, self.scene
        P = sum(self.lattices[k].particle_count for k in f.tree_template)
        N = sum(f.templates[k].leaf_vertex_rest.shape[0] for k in f.tree_template)
        V = sum(f.templates[k].branch_vertex_rest.shape[0] for k in f.tree_template)
        B = sum(f.templates[k].bone_count for k in f.tree_template)
        sections = design(s.noise.beta, s.dt, s.noise.f_min, s.noise_f_max).sections
        parts = {
            "voxel particles": P * (7 * 12 + 4 + 4),                 # pos, vel (x2), accel, F_big, rest; tree, key
            "noise": P * (12 * (sections + 1) + 12) * (2 if s.noise.gust_amplitude > 0 else 1),
            "leaves": N * (5 * 12 + 4),
            "branches": V * 24 + B * (12 * 6 + 16 + 48 * 2),
        }
        if self.wind_plan is not None:  # per slot: birth, pos, dir, vel, speed0, arc, cell, entry; per cell: count, start
            parts["wind"] = self.wind_plan.slot_count * 56 + self.wind_plan.cell_count * 8
        total = sum(parts.values())
        limit, largest = self.rt.memory_limits()
        biggest = P * 12 * (sections + 1)  # the noise state is the largest single buffer
        gib = lambda b: f"{b / 2**30:.2f} GiB"
        if total > 0.9 * limit or biggest > largest:
            detail = ", ".join(f"{k} {gib(v)}" for k, v in parts.items())
            raise DeviceError(f"this scene needs about {gib(total)} of device memory ({detail}; largest buffer "
                              f"{gib(biggest)}), but {self.rt.description} has {gib(limit)} (largest buffer "
                              f"{gib(largest)}): lower forest.count, raise lattice.voxel_size, or choose a bigger "
                              "device with --device")
        return {k: int(v) for k, v in parts.items()} | {"total": int(total), "device": int(limit)}

    def _tree_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box (T,3) lo, hi of every tree's lattice."""
        lo, hi = [], []
        for tree, k in enumerate(self.forest.tree_template):
            la = self.lattices[k]
            corners = la.origin + la.h * np.array(np.meshgrid(*[[0, n] for n in la.dims], indexing="ij")).reshape(3, -1).T
            m = self.forest.tree_transform[tree].reshape(3, 4).astype(np.float64)
            world = corners @ m[:, :3].T + m[:, 3]
            lo.append(world.min(0))
            hi.append(world.max(0))
        return np.array(lo), np.array(hi)

    def _place(self, entity: str, per_template: list[np.ndarray]):
        """World rest positions of one entity, expanded from its templates on the device."""
        rt, d = self.rt, self.dev
        out = rt.empty(getattr(self, entity).count * 12)
        ops.forest_place(rt, getattr(self, entity).count, d[f"{entity}.tree"], d[f"{entity}.start"],
                         d[f"{entity}.template_start"], d["transform"],
                         rt.to_device(np.concatenate(per_template).astype(np.float32)), out)
        return out

    # State: changes every step ----------------------------------------------------------
    def _build_state(self) -> None:
        rt, s = self.rt, self.scene
        P, B, L = self.particle_count, self.bones.count, self.leaves.count
        copy = lambda src, n: rt.copy(src, n * 12)
        self.particle_pos = [copy(self.particle_rest, P), rt.empty(P * 12)]
        self.particle_vel = [rt.zeros(P * 12), rt.empty(P * 12)]
        self.particle_accel = rt.zeros(P * 12)
        self.force_big = rt.zeros(P * 12)
        keys = np.concatenate([self.lattices[k].particle_key for k in self.forest.tree_template])
        self.noise = NoiseBank(rt, keys, self.particles.element_tree, s.noise.beta, s.dt, s.scene.seed, s.noise.f_min,
                               s.noise_f_max)
        self.gust = None
        if self.gust_on:
            g = self.gusts
            local = np.arange(g.count, dtype=np.int64) - g.tree_start[g.element_tree]
            self.gust = NoiseBank(rt, local.astype(np.uint32), g.element_tree, s.noise.beta, s.dt, s.scene.seed,
                                  s.noise.f_min, s.noise_f_max, stream_base=2)
        self.tip_pos = copy(self.bone_rest_tail, B)
        self.tip_vel = rt.zeros(B * 12)
        self.tip_target = rt.empty(B * 12)
        self.tip_home = copy(self.bone_rest_tail, B)
        self.bone_sum = rt.empty(B * 16)
        self.bone_head = copy(self.bone_rest_head, B)
        identity = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32), (B, 1))
        self.bone_matrix = [rt.to_device(identity), rt.to_device(identity)]  # [previous step, this step]
        self.branch_pos = copy(self.branch_rest, self.branch_vertex_count)
        N = self.leaf_vertex_count
        self.leaf_pos = [copy(self.leaf_rest, N), rt.empty(N * 12)]
        self.leaf_vel = [rt.zeros(N * 12), rt.empty(N * 12)]
        self.leaf_driver = rt.to_device(-np.ones(max(L, 1), np.int32))
        self.leaf_drive = rt.zeros(L * 12)
        self.wind = None
        if self.wind_plan:
            self.wind = WindField(rt, self.wind_plan, s.wind, s.scene.seed, s.dt)
            self.wind.warm_up()

    # Checkpoints -------------------------------------------------------------------------
    def _state_buffers(self) -> dict:
        """Every device buffer that carries state from one step to the next (and the few that a
        step overwrites, so that a restored run is bit-identical without reasoning about which)."""
        P, B, N, L = self.particle_count, self.bones.count, self.leaf_vertex_count, self.leaves.count
        f4, i4 = np.float32, np.int32
        out = {"particle_pos": (self.particle_pos[0], (P, 3), f4), "particle_vel": (self.particle_vel[0], (P, 3), f4),
               "particle_accel": (self.particle_accel, (P, 3), f4), "force_big": (self.force_big, (P, 3), f4),
               "noise_state": (self.noise.d_state, (self.noise.count * 3 * (self.noise.filter.sections + 1),), f4),
               "tip_pos": (self.tip_pos, (B, 3), f4), "tip_vel": (self.tip_vel, (B, 3), f4),
               "tip_target": (self.tip_target, (B, 3), f4), "tip_home": (self.tip_home, (B, 3), f4),
               "bone_head": (self.bone_head, (B, 3), f4), "bone_matrix_prev": (self.bone_matrix[0], (B, 12), f4),
               "bone_matrix": (self.bone_matrix[1], (B, 12), f4), "branch_pos": (self.branch_pos, (self.branch_vertex_count, 3), f4),
               "leaf_pos": (self.leaf_pos[0], (N, 3), f4), "leaf_vel": (self.leaf_vel[0], (N, 3), f4),
               "leaf_driver": (self.leaf_driver, (max(L, 1),), i4), "leaf_drive": (self.leaf_drive, (L, 3), f4)}
        if self.gust is not None:
            out["gust_state"] = (self.gust.d_state, (self.gust.count * 3 * (self.gust.filter.sections + 1),), f4)
        if self.wind is not None:
            w, n = self.wind, self.wind.plan.slot_count
            out.update(wind_birth=(w.birth, (max(n, 1),), i4), wind_pos=(w.pos, (n, 3), f4), wind_dir=(w.dir, (n, 3), f4),
                       wind_speed0=(w.speed0, (n,), f4), wind_arc=(w.arc, (n,), f4), wind_vel=(w.vel, (n, 3), f4),
                       wind_unborn=(w.unborn, (len(w.plan.segments) * 2,), i4))
        return out

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The whole simulation state at the current frame, as host arrays (see :meth:`restore`)."""
        arrays = {name: self.rt.to_host(buf, shape, dtype) for name, (buf, shape, dtype) in self._state_buffers().items()}
        arrays["counters"] = np.array([self.step_count, self.frame_time], np.int64)
        return arrays

    def restore(self, arrays: dict) -> None:
        """Continue from a :meth:`checkpoint` of the same scene: the run goes on bit for bit.
        Raises ValueError, before writing anything, when a buffer is missing or has another shape."""
        buffers = self._state_buffers()
        for name, (buf, shape, dtype) in buffers.items():
            if name not in arrays:
                raise ValueError(f"checkpoint has no {name!r}")
            if np.shape(arrays[name]) != tuple(shape):
                raise ValueError(f"checkpoint {name!r} has shape {np.shape(arrays[name])}, this scene needs {tuple(shape)}")
        if "counters" not in arrays:
            raise ValueError("checkpoint has no 'counters'")
        for name, (buf, shape, dtype) in buffers.items():
            a = np.ascontiguousarray(arrays[name], dtype)
            if a.nbytes:
                self.rt.to_device_into(a, buf)
        self.rt.queue.finish()
        self.step_count, self.frame_time = (int(x) for x in arrays["counters"])

    # Stepping ---------------------------------------------------------------------------
    def _mark(self, stage: str) -> None:
        """With stage timing on, wait for the device and charge the time since the last mark to ``stage``."""
        if self.stage_seconds is None:
            return
        self.rt.queue.finish()
        now = time.perf_counter()
        self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + now - self._mark_time
        self._mark_time = now

    def step(self) -> None:
        """One simulation step, SPEC §7."""
        s, d, rt, dt = self.scene, self.dev, self.rt, self.scene.dt
        paper = self.paper
        P = self.particles
        if self.stage_seconds is not None:
            self.rt.queue.finish()
            self._mark_time = time.perf_counter()
        # noise (F_small's random part)
        self.noise.advance(self.step_count)
        if self.gust is not None:
            self.gust.advance(self.step_count)
        self._mark("noise_advance")
        # wind: birth / split / advance / age / die; bin into collision cells; F_big gather
        if self.wind is not None:
            self.wind.emit_and_advance(self.step_count)
            self._mark("wind_emit_advance")
            self.wind.collide(P.count, d["particles.tree"], d["tree_h"], self.particle_pos[0], self.particle_vel[0],
                              self.force_big, mark=self._mark)
        # F_vp = F_big + F_small (noise + inter-particle + tether): integrate voxel particles, a_vp recorded
        ops.lattice_integrate(rt, P.count, dt, s.lattice.k_link, 0.0 if paper else s.lattice.k_tether,
                              s.lattice.damping, s.noise.amplitude, s.noise.gust_amplitude, d["particles.tree"],
                              d["particles.start"], d["particles.template_start"], d["neighbors"], d["pinned"],
                              self.particle_rest, self.noise.d_value, d["gusts.start"], d["gust_node"],
                              d["gust_weight"], self.gust.d_value if self.gust else self.noise.d_value, self.force_big,
                              self.particle_pos[0], self.particle_vel[0], self.particle_pos[1], self.particle_vel[1],
                              self.particle_accel)
        self.particle_pos.reverse()
        self.particle_vel.reverse()
        self._mark("lattice_integrate")
        # effectors: F = a/R, integrate; IK over each tree's bones, then SSD skinning
        r_min = 0.0 if paper else s.leaves.r_min
        ops.branches_drive(rt, self.bones.count, dt, r_min, s.bones.damping, d["bones.tree"], d["bones.start"],
                           d["bones.template_start"], d["particles.start"], d["tree_scale"], d["tree_h"],
                           d["tip_particle"], d["tip_R"], self.particle_accel, self.particle_pos[0],
                           self.particle_rest, self.bone_rest_tail, self.tip_pos, self.tip_vel, self.tip_target,
                           self.tip_home)
        self._mark("branches_drive")
        self.bone_matrix.reverse()
        ops.branches_solve(rt, self.forest.tree_count, dt, 0.0 if paper else s.bones.return_rate, 0 if paper else 1,
                           d["bones.start"], d["bones.template_start"], d["bone_parent"], self.bone_rest_head,
                           self.bone_rest_tail, self.tip_home, self.tip_target, self.bone_sum, self.tip_pos, self.tip_vel,
                           self.bone_head, self.bone_matrix[1])
        self._mark("branches_solve")
        ops.branches_skin(rt, self.branch_vertex_count, d["branch_vertices.tree"], d["branch_vertices.start"],
                          d["branch_vertices.template_start"], d["bones.start"], d["skin_bones"], d["skin_weights"],
                          self.bone_matrix[1], self.branch_rest, self.branch_pos)
        self._mark("branches_skin")
        # leaves: driver (steps 1-2), springs + drive + petiole tie (step 3), integrate
        ops.leaves_drive(rt, self.leaves.count, r_min, d["leaves.tree"], d["leaves.start"], d["leaves.template_start"],
                         d["leaf_vertex_start"], d["leaf_vertices.start"], d["leaf_vertices.template_start"],
                         d["vertex_particle"], d["vertex_R"], d["particles.start"], d["tree_scale"], d["tree_h"],
                         self.particle_accel, self.leaf_driver, self.leaf_drive)
        self._mark("leaves_drive")
        n = self.leaf_substeps
        lv = s.leaves
        for k in range(n):
            ops.leaves_integrate(rt, self.leaf_vertex_count, dt / n, (k + 1) / n, dt, lv.stiffness, lv.k_petiole,
                                 lv.k_tip, lv.damping, lv.d_petiole, lv.d_tip, 0.0 if paper else lv.tie,
                                 d["leaf_vertices.tree"], d["leaf_vertices.start"], d["leaf_vertices.template_start"],
                                 d["leaves.start"], d["leaves.template_start"], d["bones.start"],
                                 d["vertex_leaf"], d["vertex_petiole"], d["leaf_bone"], d["spring_start"],
                                 d["spring_other"], d["spring_weight"], self.bone_matrix[0],
                                 self.bone_matrix[1], self.leaf_rest, self.leaf_driver, self.leaf_drive,
                                 self.leaf_pos[0], self.leaf_vel[0], self.leaf_pos[1], self.leaf_vel[1])
            self.leaf_pos.reverse()
            self.leaf_vel.reverse()
        self._mark("leaves_integrate")
        self.step_count += 1

    def run(self, frames, voxels: bool = False):
        """Yield a :class:`Frame` for each frame number in ``frames`` (ascending). Frame f is
        always the state ``time.preroll`` + f / fps seconds after the start, whatever range is
        asked for, so that ranges split over farm machines give the same frames. Raises
        :class:`SimulationError` (after the good frames have been yielded) when a stage produces
        NaN, inf or a runaway speed."""
        frames = sorted(int(x) for x in frames)
        if frames and frames[0] < self.frame_time:
            raise ValueError(f"frame {frames[0]} is before the simulation's current frame {self.frame_time}")
        self.preroll()
        for index in frames:
            started = time.perf_counter()
            for _ in range((index - self.frame_time) * self.scene.time.substeps):
                self.step()
            self.frame_time = index
            yield self._frame(index, voxels, time.perf_counter() - started)

    def preroll(self) -> None:
        """Simulate ``time.preroll`` seconds before frame 0, once (``run`` calls it)."""
        if self.step_count == 0:
            for _ in range(round(self.scene.time.preroll / self.scene.dt)):
                self.step()

    # Frames and checks --------------------------------------------------------------------
    SPEED_LIMIT = 100.0  # m/s: nothing in a swaying tree moves this fast

    def _frame(self, index: int, voxels: bool, seconds: float) -> Frame:
        rt = self.rt
        host = lambda buf, n: rt.to_host(buf, (n, 3), np.float32)
        # Particle positions come back only when asked for: an unpinned particle's position cannot
        # go bad without its velocity going bad first (x += v dt), and that is checked.
        particle_vel = host(self.particle_vel[0], self.particle_count)
        particle_pos = host(self.particle_pos[0], self.particle_count) if voxels else None
        tips = host(self.tip_pos, self.bones.count)
        branch = host(self.branch_pos, self.branch_vertex_count)
        leaf, leaf_vel = host(self.leaf_pos[0], self.leaf_vertex_count), host(self.leaf_vel[0], self.leaf_vertex_count)
        checks = [("lattice", particle_vel, self.particles), ("branches", tips, self.bones),
                  ("branches", branch, self.branch_vertices), ("leaves", leaf, self.leaf_vertices),
                  ("leaves", leaf_vel, self.leaf_vertices)]
        if voxels:
            checks.insert(0, ("lattice", particle_pos, self.particles))
        nan_count = 0
        for stage, array, entity in checks:
            bad = ~np.isfinite(array).all(axis=1)
            nan_count += int(bad.sum())
            if bad.any():
                tree = int(entity.element_tree[np.argmax(bad)])
                raise SimulationError(f"frame {index}: stage {stage!r} produced NaN/inf in tree {tree} "
                                      f"({int(bad.sum())} elements); earlier frames are kept")
        speeds = {"lattice": (particle_vel, self.particles), "leaves": (leaf_vel, self.leaf_vertices)}
        stats = {"step": self.step_count, "seconds": round(seconds, 4), "nan_count": nan_count}
        for stage, (vel, entity) in speeds.items():
            speed = np.linalg.norm(vel, axis=1) if len(vel) else np.zeros(1)
            stats[f"max_speed_{stage}"] = float(speed.max())
            if speed.max() > self.SPEED_LIMIT:
                tree = int(entity.element_tree[np.argmax(speed)])
                raise SimulationError(f"frame {index}: stage {stage!r} reached {speed.max():.3g} m/s in tree {tree} "
                                      f"(limit {self.SPEED_LIMIT:g} m/s); earlier frames are kept")
        frame = Frame(index, leaf, branch, stats, particle_pos)
        if self.wind is not None:
            snap = self.wind.snapshot()
            force = host(self.force_big, self.particle_count)
            frame.wind_positions, frame.wind_stage, frame.wind_speed = snap["positions"], snap["stage"], snap["speed"]
            frame.particle_wind_force = np.linalg.norm(force, axis=1).astype(np.float32)
            stats.update(wind_particles=int(len(snap["positions"])), wind_dropped=snap["dropped"],
                         wind_orphaned=snap["orphaned"],
                         wind_force_max=float(frame.particle_wind_force.max(initial=0.0)),
                         wind_hit_particles=int(np.count_nonzero(frame.particle_wind_force)))
        return frame

    def _build_topology(self) -> Topology:
        f = self.forest
        lv, bv = self.leaf_vertices, self.branch_vertices
        leaf_tris, branch_tris, leaf_of_vertex, leaf_particle, branch_particle = [], [], [], [], []
        for tree, k in enumerate(f.tree_template):
            t, la = f.templates[k], self.lattices[k]
            base = self.particles.tree_start[tree]
            leaf_tris.append(t.leaf_triangles + lv.tree_start[tree])
            branch_tris.append(t.branch_triangles + bv.tree_start[tree])
            leaf_of_vertex.append(t.leaf_vertex_leaf + self.leaves.tree_start[tree])
            leaf_particle.append(la.leaf_vertex_particle + base)
            branch_particle.append(la.bone_tip_particle[t.branch_vertex_bones[:, 0]] + base)
        rt = self.rt
        return Topology(
            leaf_triangles=np.concatenate(leaf_tris).astype(np.int32),
            branch_triangles=np.concatenate(branch_tris).astype(np.int32),
            leaf_rest_positions=rt.to_host(self.leaf_rest, (self.leaf_vertex_count, 3), np.float32),
            branch_rest_positions=rt.to_host(self.branch_rest, (self.branch_vertex_count, 3), np.float32),
            leaf_vertex_tree=lv.element_tree, branch_vertex_tree=bv.element_tree,
            leaf_vertex_leaf=np.concatenate(leaf_of_vertex).astype(np.int32),
            leaf_vertex_particle=np.concatenate(leaf_particle).astype(np.int32),
            leaf_vertex_petiole=np.concatenate([f.templates[k].leaf_vertex_petiole for k in f.tree_template]).astype(np.uint8),
            branch_vertex_particle=np.concatenate(branch_particle).astype(np.int32),
            tree_template=f.tree_template, tree_transform=f.tree_transform,
        )

    def _build_stats(self) -> dict:
        f = self.forest
        return {
            "device": self.rt.description,
            "fidelity": self.scene.scene.fidelity,
            "trees": f.tree_count,
            "templates": [dict(name=t.name, **t.counts(), lattice=la.stats()) for t, la in zip(f.templates, self.lattices)],
            "leaf_vertices": self.leaf_vertex_count,
            "branch_vertices": self.branch_vertex_count,
            "voxel_particles": self.particle_count,
            "bones": self.bones.count,
            "leaf_triangles": int(len(self.topology.leaf_triangles)),
            "branch_triangles": int(len(self.topology.branch_triangles)),
            "dt": self.scene.dt,
            "leaf_substeps": self.leaf_substeps,
            "winds": self._wind_stats(),
            "device_memory_estimate": self.memory_estimate,
        }

    def _wind_stats(self) -> list[dict]:
        p = self.wind_plan
        if p is None:
            return []
        lo, hi = self.tree_box
        out = []
        for w, path in enumerate(p.paths):
            inside = np.all((hi >= p.space_lo[w]) & (lo <= p.space_hi[w]), axis=1)
            out.append({"index": w, "length": round(path.length, 3),
                        "slots": int(sum(s.slots for s in p.segments if s.wind == w)), "needed": p.needed[w],
                        "space_lo": p.space_lo[w].tolist(), "space_size": (p.space_hi[w] - p.space_lo[w]).tolist(),
                        "cells": int(p.space_cell_start[w + 1] - p.space_cell_start[w]),
                        "cell_edge": float(p.space_edge[w]), "trees_inside": int(inside.sum())})
        return out
