"""The simulation: a :class:`~clsway.model.Model` (uploaded once), a :class:`~clsway.model.State`
(changed every step) and the :class:`~clsway.model.Params`, on one backend (an OpenCL device, or
the NumPy reference); :meth:`Simulation.step` reads top to bottom like the method's step order
(docs/method.md, "One step").
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .runtime import get_backend
from .build import Build, largest_buffer, memory_estimate
from .errors import DeviceError, SimulationError
from .model import Model, Params, State
from .scene import Scene
from .stages import branches, collide, contacts, forest, lattice, leaves, noise, watchdog, wind
from .tiles import WHOLE, TileSpec
from .topology import Frame

CHECKPOINT_VERSION = 2  # 2: fields named as declared in clsway.model (1: hand-listed buffers)


class Simulation:
    """``Simulation(scene, device=None, tile=None)``; ``for frame in sim.run(frames): ...``.
    ``device``: an OpenCL device (``'platform[:device]'``, see :mod:`clsway.runtime`), a backend,
    or ``"numpy"`` for the NumPy reference (slow: for tests and small scenes). ``tile``: a
    :class:`~clsway.tiles.TileSpec` (or ``"K/N"``): simulate that tile of the forest only; its
    frames hold its own trees, bit for bit as in the whole forest's (clsway.tiles). ``trees``:
    instead, just these trees (whole-forest indices). ``leaves=False``: no leaves (the bones and
    the lattice move the same; the frames' leaf arrays are empty)."""

    SPEED_LIMIT = 100.0  # m/s: nothing in a swaying tree moves this fast
    WIND_IN_DAMPING = 4.0  # the wind-in's damping factor: 1.5 1/s x 4 is about critical for the sway (2 sqrt(k_tether))

    def __init__(self, scene: Scene, device=None, tile: TileSpec | str | None = None, trees=None, leaves: bool = True):
        t0 = time.perf_counter()
        self.scene = scene.validate()
        self.tile = TileSpec.parse(tile) if isinstance(tile, str) else (tile or WHOLE)
        self.backend = get_backend(device)
        self.build = Build(self.scene, self.tile, trees, self.backend.lattice_lanes, leaves)
        t1 = time.perf_counter()
        self.dims = self.build.dims()
        self.memory_estimate = self._check_memory()
        self.params = Params.from_scene(self.scene, **self.build.derived_params())
        self.model = self._build_model()
        self.state = self._build_state()
        self.topology = self.build.topology(self.model.host("leaf_vertex_rest"), self.model.host("branch_vertex_rest"))
        t2 = time.perf_counter()
        self.stats = {"device": self.backend.description, **self.build.stats(),
                      "leaf_triangles": int(len(self.topology.leaf_triangles)),
                      "branch_triangles": int(len(self.topology.branch_triangles)),
                      "device_memory_estimate": self.memory_estimate,
                      **({"tile": str(self.tile), "tile_trees": int(self.build.tree_output.sum()),
                          "halo_trees": int((~self.build.tree_output).sum())} if self.tile.count > 1 else {}),
                      "build_seconds": {**self.build.seconds, "upload": round(t2 - t1, 3), "total": round(t2 - t0, 3)}}
        self.step_count = 0
        self.frame_time = 0  # the frame number the state is at
        self._started = False
        self._skinned = True  # the branch vertices start at rest, as the bones do
        self._startup_done = 0  # start-up steps run (the progress of Simulation.preroll)
        self.stage_seconds: dict[str, float] | None = None  # set to {} to time each stage (clsway bench)
        self.stage_bytes: dict[str, int] = {}  # floor of the bytes each stage's launches bound, summed over steps

    @property
    def wind_plan(self):
        return self.build.wind_plan

    # Building -----------------------------------------------------------------------------
    def _check_memory(self) -> dict:
        """Estimate the memory the scene needs from the declarations, before allocating any of
        it, and refuse (DeviceError, with the numbers and what to reduce) when it will not fit."""
        parts = memory_estimate(self.dims)
        total = sum(parts.values())
        limit, largest = self.backend.memory_limits()
        name, biggest = largest_buffer(self.dims)
        gib = lambda b: f"{b / 2**30:.2f} GiB"
        if total > 0.9 * limit or biggest > largest:
            detail = ", ".join(f"{k} {gib(v)}" for k, v in parts.items())
            where = f"tile {self.tile} of this scene" if self.tile.count > 1 else "this scene"
            raise DeviceError(f"{where} needs about {gib(total)} of device memory ({detail}; largest buffer "
                              f"{name} {gib(biggest)}), but {self.backend.description} has {gib(limit)} (largest "
                              f"buffer {gib(largest)}): cut the forest into more tiles (--tiles with --dask, "
                              "--tile K/N), lower forest.count, raise lattice.voxel_size, or choose a bigger device "
                              "with --device")
        return {k: int(v) for k, v in parts.items()} | {"total": int(total), "device": int(limit)}

    def _build_model(self) -> Model:
        model = Model.allocate(self.backend, self.dims, self.build.model_arrays())
        for name, (entity, positions) in self.build.template_positions().items():
            forest.place(model, entity, positions, name)
        lattice.rest_link(model)
        return model

    def _build_state(self) -> State:
        m, d = self.model, self.dims
        identity = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32), (d["bones"], 1))
        state = State.allocate(self.backend, d, {
            "particle_pos": m.particle_rest, "tip_pos": m.bone_rest_tail, "tip_home": m.bone_rest_tail,
            "bone_head": m.bone_rest_head, "bone_matrix": identity, "branch_vertex_pos": m.branch_vertex_rest,
            "leaf_vertex_pos": m.leaf_vertex_rest, "leaf_driver": -np.ones(d["leaves"], np.int32),
            "wind_birth": -np.ones(d["wind_slots"], np.int32)})
        state.write("bone_matrix", identity, back=True)  # the previous step's transforms too
        for bank in ("noise", "gust") if self.build.gust_on else ("noise",):
            noise.init(m, self.params, state, bank=bank)
            noise.current(m, self.params, state, bank=bank)  # both samples: no ramp from zero
        return state

    # Checkpoints -------------------------------------------------------------------------
    def checkpoint(self) -> dict[str, np.ndarray]:
        """The whole simulation state at the current frame, as host arrays (see :meth:`restore`)."""
        self.skin()
        return {**self.state.checkpoint(), **self._checkpoint_counters()}

    def _checkpoint_counters(self) -> dict[str, np.ndarray]:
        return {"counters": np.array([self.step_count, self.frame_time], np.int64),
                "version": np.array(CHECKPOINT_VERSION, np.int64)}

    def checkpoint_stream(self, chunk_bytes: int = 64 << 20):
        """The :meth:`checkpoint` as ``(key, shape, dtype, pieces)``, each ``pieces`` an iterator
        of host arrays of whole rows, downloaded as they are consumed: a checkpoint written from
        this holds at most ``chunk_bytes`` of the state in memory at a time."""
        self.skin()
        for key, name, back in self.state.checkpoint_keys():
            f = self.state.FIELDS[name]
            yield key, f.resolve(self.dims), np.dtype(f.dtype), self.state.host_chunks(name, back, chunk_bytes)
        for key, value in self._checkpoint_counters().items():
            yield key, value.shape, value.dtype, iter([value])

    def restore(self, arrays: dict) -> None:
        """Continue from a :meth:`checkpoint` of the same scene (a dict, or an open .npz, whose
        arrays are then read one at a time): the run goes on bit for bit. Raises ValueError,
        before writing anything, when the checkpoint is of another version or an array is missing
        or has another shape."""
        version = int(np.asarray(arrays.get("version", 1)))
        if version != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {version}, this clsway reads {CHECKPOINT_VERSION}")
        if "counters" not in arrays:
            raise ValueError("checkpoint has no 'counters'")
        self.state.restore(arrays)
        self.step_count, self.frame_time = (int(x) for x in arrays["counters"])
        self._started = True
        self._skinned = True  # the checkpoint's branch vertices were skinned to its bones

    # Stepping ---------------------------------------------------------------------------
    def _begin_marks(self) -> None:
        """Start charging time (with stage timing on: from when the device is idle) and bytes to the next :meth:`_mark`."""
        if self.stage_seconds is not None:
            self.backend.finish()
            self._mark_time = time.perf_counter()
        self._mark_bytes = self.backend.bytes_moved

    def _mark(self, stage: str) -> None:
        """Charge the time (with stage timing on: waiting for the device) and the bytes bound
        since the last mark to ``stage``."""
        self.stage_bytes[stage] = self.stage_bytes.get(stage, 0) + self.backend.bytes_moved - self._mark_bytes
        self._mark_bytes = self.backend.bytes_moved
        if self.stage_seconds is None:
            return
        self.backend.finish()
        now = time.perf_counter()
        self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + now - self._mark_time
        self._mark_time = now

    STARTUP_REPORT_STEPS = 24  # a start-up's progress every this many steps (the queue drained each time)

    @property
    def startup_steps(self) -> int:
        """Steps before frame 0 still to run: the wind-in, the settle and the preroll."""
        if self.step_count != 0 or self._started:
            return 0
        return self.scene.startup_steps

    def _startup_step(self, on_step) -> None:
        self.step()
        if on_step is not None:
            self._startup_done += 1
            if self._startup_done % self.STARTUP_REPORT_STEPS == 0:
                self.backend.finish()  # the steps are queued, not done, until the device says so
                on_step(self.STARTUP_REPORT_STEPS)

    def start(self, on_step=None) -> None:
        """Before the first step: the wind has been blowing (its particles fill the paths); in
        improved fidelity the trees start in equilibrium with the forcing of the moment, then,
        with a wind, move ``time.wind_in`` seconds damped (``WIND_IN_DAMPING`` x) into the wind,
        then ``time.settle`` seconds before frame 1 (unseen steps before step 0 where the
        preroll is shorter). Timed in ``stats["build_seconds"]["settle"]``."""
        started = time.perf_counter()
        self._started = True
        m, p, s, plan = self.model, self.params, self.state, self.wind_plan
        if plan is not None:
            wind.warm_up(m, p, s, plan, plan.warmup_steps - p.settle_steps - p.wind_in_steps)
        if p.settle_iterations:
            self._settle()
        self.step_count = -p.settle_steps - p.wind_in_steps
        if p.wind_in_steps:
            # The wind's mean force, held, bends the crossed crowns; from there the real wind
            # (particles that come and go) made them ring 14x harder than from rest: so the
            # trees are walked into the wind instead, damped about critically for their sway.
            normal = self.params
            most = 1.0 / normal.dt  # a step takes at most the whole velocity away (Scene.validate)
            self.params = replace(normal, lattice_damping=min(normal.lattice_damping * self.WIND_IN_DAMPING, most),
                                  bone_damping=min(normal.bone_damping * self.WIND_IN_DAMPING, most))
            try:
                for _ in range(p.wind_in_steps):
                    self._startup_step(on_step)
            finally:
                self.params = normal
        for _ in range(p.settle_steps):
            self._startup_step(on_step)
        self.stats["build_seconds"]["settle"] = round(time.perf_counter() - started, 3)

    def _settle(self) -> None:
        """Voxel particles in equilibrium with the noise and gusts of the moment (each bank's
        values hold its filter's current output since the build), then bones and leaves where
        their particles carry them, all at rest."""
        m, p, s = self.model, self.params, self.state
        # The wind is left out: against its instantaneous force (spiky: particles come and go)
        # or its mean over the last half second of the warm-up, the crossed trees' leaves whipped
        # twice as hard in the first seconds as from rest (measured on two corridor trees).
        lattice.relax(m, p, s, p.settle_iterations)
        branches.place(m, p, s)
        leaves.carry(m, p, s)

    def step(self) -> None:
        """One simulation step (docs/method.md, "One step")."""
        if not self._started:
            self.start()
        m, p, s, plan = self.model, self.params, self.state, self.wind_plan
        self._begin_marks()
        if self.step_count % p.noise_stride == 0:                   # a new noise sample:
            interval = self.step_count // p.noise_stride
            noise.advance(m, p, s, interval)                        # F_small's random part
            if self.build.gust_on:
                noise.advance(m, p, s, interval, bank="gust")       # and its spatially correlated gusts
        self._mark("noise_advance")
        if plan is not None:
            wind_step = self.step_count + plan.warmup_steps
            wind.emit(m, p, s, plan, wind_step)                     # births and splits
            wind.advance(m, p, s, wind_step)                        # motion, ageing, deaths
            self._mark("wind_emit_advance")
            collide.bin_wind(m, p, s)                               # wind particles into collision cells
            self._mark("collide_bin")
            collide.gather(m, p, s)                                 # F_big per voxel particle
            self._mark("collide_gather")
        lattice.integrate(m, p, s, lattice.noise_blend(self.step_count, p.noise_stride))  # F_vp = F_big + F_small; a_vp
        self._mark("lattice_integrate")
        branches.drive(m, p, s)                                     # effectors: F = a_vp / R
        self._mark("branches_drive")
        branches.solve(m, p, s)                                     # IK over each tree's bones
        self._mark("branches_solve")
        leaves.drive(m, p, s, self.step_count)                      # each leaf's driver vertex; its flutter
        self._mark("leaves_drive")
        leaves.integrate(m, p, s)                                   # mass-spring leaves, petiole tie
        self._mark("leaves_integrate")
        self.step_count += 1
        self._skinned = False  # the branch vertices are skinned when a frame or checkpoint reads them

    def skin(self) -> None:
        """The branch vertices skinned (SSD) to the bones as they stand, if a step has moved the
        bones since: once a frame, not every step (nothing in a step reads the skinned vertices,
        and skinning is a pure function of the bones, so the frame's vertices are the same bits)."""
        if self._skinned:
            return
        self._begin_marks()
        branches.skin(self.model, self.params, self.state)
        self._mark("branches_skin")
        self._skinned = True

    def run(self, frames, voxels: bool = False):
        """Yield a :class:`Frame` for each frame number in ``frames`` (ascending). Frame f is
        always the state ``time.preroll`` + f / fps seconds after the start, whatever range is
        asked for, so that ranges split over farm machines give the same frames. Raises
        :class:`SimulationError` (after the good frames have been yielded) when a stage produces
        NaN, inf or a runaway speed."""
        for index in sorted(int(x) for x in frames):  # advance refuses a frame before the current one
            started = time.perf_counter()
            self.advance(index)
            yield self._frame(index, voxels, time.perf_counter() - started)

    def advance(self, frame: int) -> None:
        """Step to frame ``frame`` without producing it (``run`` yields it; a job walks its
        lead-in to the first frame it is asked for this way, checkpointing on the way)."""
        if frame < self.frame_time:
            raise ValueError(f"frame {frame} is before the simulation's current frame {self.frame_time}")
        self.preroll()
        for _ in range((frame - self.frame_time) * self.scene.time.substeps):
            self.step()
        self.frame_time = frame

    def preroll(self, on_step=None) -> None:
        """Simulate ``time.preroll`` seconds before frame 0, once (``run`` calls it), the start
        first; ``on_step(n)`` as each n of those steps is done (:attr:`startup_steps` in all)."""
        if self.step_count == 0:
            if not self._started:
                self.start(on_step)
            for _ in range(round(self.scene.time.preroll / self.scene.dt)):
                self._startup_step(on_step)
            if on_step is not None:
                self.backend.finish()
                on_step(self._startup_done % self.STARTUP_REPORT_STEPS)

    # Frames and checks --------------------------------------------------------------------
    def _contacts(self, stats: dict) -> tuple[np.ndarray, np.ndarray]:
        """The frame's leaf and branch vertices with its contacts resolved (the state is left as
        it is); the contacts found go into the frame's stats."""
        started = time.perf_counter()
        m, p, s = self.model, self.params, self.state
        try:
            # the tile's own contacts only, so that the tiles' counts add up to the forest's
            stats.update(contacts.resolve(m, p, s, self.build.output_rows("leaf_vertex"), self.build.output_rows("bone")))
        except RuntimeError as exc:
            raise SimulationError(f"frame {self.frame_time}: stage 'contacts': {exc}; earlier frames are kept") from None
        out = s.host("leaf_vertex_contact_pos"), s.host("branch_vertex_contact_pos")
        if self.stage_seconds is not None:
            self.stage_seconds["contacts"] = self.stage_seconds.get("contacts", 0.0) + time.perf_counter() - started
        return out

    def _own(self, array: np.ndarray | None, entity: str) -> np.ndarray | None:
        """The rows of the tile's own trees (its halo's are simulated, not shown)."""
        rows = self.build.output_rows(entity)
        return array if array is None or rows is None else array[rows]

    def _frame(self, index: int, voxels: bool, seconds: float) -> Frame:
        self.skin()
        m, s, b = self.model, self.state, self.build
        # Checked on the device (two numbers per block of rows come back); downloaded: what the
        # frame holds. Particle positions only when asked for: an unpinned particle's position
        # cannot go bad without its velocity going bad first (x += v dt), and that is checked.
        checks = [("lattice", "particle_vel", b.particles), ("branches", "tip_pos", b.bones),
                  ("branches", "branch_vertex_pos", b.branch_vertices), ("leaves", "leaf_vertex_pos", b.leaf_vertices),
                  ("leaves", "leaf_vertex_vel", b.leaf_vertices)]
        if voxels:
            checks.insert(0, ("lattice", "particle_pos", b.particles))
        health = {}
        for stage, name, entity in checks:
            health[name] = h = watchdog.scan(m, s, name, entity.count)
            if h.bad:
                tree = int(b.tree_global[entity.element_tree[h.first_bad]])
                raise SimulationError(f"frame {index}: stage {stage!r} produced NaN/inf in tree {tree} "
                                      f"({h.bad} elements); earlier frames are kept")
        particle_pos = s.host("particle_pos") if voxels else None
        stats = {"step": self.step_count, "seconds": round(seconds, 4)}
        if self.params.contacts:
            leaf, branch = self._contacts(stats)
        else:
            leaf, branch = s.host("leaf_vertex_pos"), s.host("branch_vertex_pos")
        for stage, name, entity in (("lattice", "particle_vel", b.particles), ("leaves", "leaf_vertex_vel", b.leaf_vertices)):
            speed = health[name].largest
            stats[f"max_speed_{stage}"] = speed
            if speed > self.SPEED_LIMIT:
                tree = int(b.tree_global[entity.element_tree[np.argmax(np.linalg.norm(s.host(name), axis=1))]])
                raise SimulationError(f"frame {index}: stage {stage!r} reached {speed:.3g} m/s in tree {tree} "
                                      f"(limit {self.SPEED_LIMIT:g} m/s); earlier frames are kept")
        leaf, branch, particle_pos = (self._own(a, entity) for a, entity in
                                      ((leaf, "leaf_vertex"), (branch, "branch_vertex"), (particle_pos, "particle")))
        frame = Frame(index, leaf, branch, stats, particle_pos)
        if self.wind_plan is not None:
            snap = wind.snapshot(s, self.wind_plan)
            frame.wind_positions, frame.wind_stage, frame.wind_speed = snap["positions"], snap["stage"], snap["speed"]
            collide.force_norm(m, s)
            frame.particle_wind_force = self._own(s.host("particle_force_norm"), "particle")
            stats.update(wind_particles=int(len(snap["positions"])), wind_dropped=snap["dropped"],
                         wind_orphaned=snap["orphaned"],
                         wind_force_max=float(frame.particle_wind_force.max(initial=0.0)),
                         wind_hit_particles=int(np.count_nonzero(frame.particle_wind_force)))
        return frame
