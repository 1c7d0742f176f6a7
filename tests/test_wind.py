"""Wind particles and collisions (paper section 4): the pool's invariants and the shape of the
wind, the collision grid, and the wind kernels against their references in the fidelity paths
the whole-tree test (tests/test_stages.py) does not take."""
import math

import numpy as np
import pytest

from clsway.backend import NumpyBackend
from clsway.errors import SceneError
from clsway.path import WindPath, collision_space
from clsway.reference import wind as ref_wind
from clsway.scene import WindSpec, WindStageSpec
from clsway.stages import collide, wind
from clsway.stages.wind import gust_factor, plan_winds
from clsway.indexing import start_offsets
from sim_helpers import assert_fields_close

DT = 1 / 96
NO_TREES = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.float32))


class Rig:
    """The winds alone (and optionally bare voxel particles), on the real declarations."""

    def __init__(self, backend, winds, boxes=NO_TREES, seed=5, paper=False, particles=None):
        self.plan = plan_winds(winds, DT, 4, 96, *boxes, paper=paper, seed=seed)
        self.model, self.params, self.state = wind.standalone(backend, self.plan, particles, boxes[2])
        self.dims = self.model.dims

    def warm_up(self):
        wind.warm_up(self.model, self.params, self.state, self.plan)

    def step(self, step):
        wind_step = step + self.plan.warmup_steps
        wind.emit(self.model, self.params, self.state, self.plan, wind_step)
        wind.advance(self.model, self.params, self.state, wind_step)

    def collide(self):
        collide.bin_wind(self.model, self.params, self.state)
        collide.gather(self.model, self.params, self.state)

    def snapshot(self):
        return wind.snapshot(self.state, self.plan)


def small_stages():
    return [WindStageSpec(births=12, cone=4.0, lifetime=0.5), WindStageSpec(births=3, split_age=0.1, cone=15.0, lifetime=0.3),
            WindStageSpec(births=1, split_age=0.1, cone=25.0, decay=2.0, lifetime=0.2)]


def curved():
    return WindSpec(points=[(0, 5, 0), (10, 5, 0), (20, 5, 10), (20, 5, 20)], stages=small_stages())


@pytest.mark.parametrize("paper", [False, True], ids=["improved", "paper"])
def test_emit_and_advance_match_the_reference(rt, paper):
    """Two winds, three stages, both fidelities (paper: later stages in world space): each step
    from the device's state on both backends; births, drops and deaths exactly, motion to 2e-5 m."""
    rig = Rig(rt, [curved(), WindSpec(points=[(0, 3, 30), (-10, 4, 30)], stages=small_stages()[:2])], paper=paper)
    born = set()
    for step in range(-rig.plan.warmup_steps, 40):
        wind_step = step + rig.plan.warmup_steps
        born |= {rig.plan.segments[b["emit_segment"]].stage for b in wind.emit_batches(rig.plan, wind_step)}
        state = rig.state.clone(NumpyBackend(rig.model.backend.lattice_lanes))
        model = rig.model.clone(state.backend)
        wind.emit(model, rig.params, state, rig.plan, wind_step)
        wind.advance(model, rig.params, state, wind_step)
        rig.step(step)
        assert_fields_close(rig.state, state, {"wind_birth": 0, "segment_unborn": 0, "wind_pos": 2e-5, "wind_dir": 2e-6,
                                               "wind_speed0": 1e-5, "wind_arc": 2e-5, "wind_vel": 2e-5})
    assert born == {0, 1, 2}  # births and both kinds of split were compared


def collide_rig(rt, n_wind=3000, n_particles=4000, seed=2):
    """Seeded random wind and voxel particles in and around one straight wind's collision space."""
    rng = np.random.default_rng(seed)
    boxes = (np.array([[-2.0, 0, -2], [6, 0, -2]]), np.array([[2.0, 8, 2], [10, 10, 2]]), np.array([0.1, 0.14], np.float32))
    spec = [WindSpec(points=[(0, 4, 0), (8, 4, 0)], radius=0.3, coupling=0.7)]
    plan = plan_winds(spec, DT, 4, 96, *boxes)
    lo = plan.space_lo[0]
    particles = (rng.uniform(lo - 0.5, lo + 3.5, (n_particles, 3)).astype(np.float32),
                 rng.normal(0, 0.5, (n_particles, 3)).astype(np.float32), np.sort(rng.integers(0, 2, n_particles)).astype(np.int32))
    rig = Rig(rt, spec, boxes, particles=particles)
    N, hi = plan.slot_count, plan.space_hi[0]
    wind_pos = rng.uniform(lo - 1, hi + 1, (N, 3)).astype(np.float32)  # some outside the space
    wind_pos[: N - n_wind] = rng.uniform(lo, lo + 3, (N - n_wind, 3))  # a dense clump
    rig.state.write("wind_pos", wind_pos)
    rig.state.write("wind_birth", np.where(rng.random(N) < 0.8, 3, -1).astype(np.int32))
    rig.state.write("wind_vel", rng.normal(0, 5, (N, 3)).astype(np.float32))
    return rig


def test_collide_matches_reference_on_random_particles(rt):
    rig = collide_rig(rt)
    reference = Rig.__new__(Rig)
    reference.__dict__.update(rig.__dict__, model=rig.model.clone(NumpyBackend(rig.model.backend.lattice_lanes)), state=rig.state.clone(NumpyBackend(rig.model.backend.lattice_lanes)))
    rig.collide()
    reference.collide()
    assert_fields_close(rig.state, reference.state, {"wind_cell": 0, "cell_near": 0, "cell_start": 0, "cell_count": 0,
                                                     "particle_force_big": 0, "tree_push": 0})
    assert rig.state.host("tree_push").sum() > 0
    cell, birth = rig.state.host("wind_cell"), rig.state.host("wind_birth")
    assert 0 < (cell >= 0).sum() < (birth >= 0).sum()  # outside particles are not binned
    near = rig.state.host("cell_near")
    assert 0 < near.sum() < len(near)
    assert np.count_nonzero(rig.state.host("particle_force_big").any(axis=1)) > 500
    # |F_big| for the frame, on the device: the twin's bits, zero exactly where F_big is
    for r in (rig, reference):
        collide.force_norm(r.model, r.state)
    assert_fields_close(rig.state, reference.state, {"particle_force_norm": 0})
    force, norm = rig.state.host("particle_force_big"), rig.state.host("particle_force_norm")
    np.testing.assert_allclose(norm, np.linalg.norm(force.astype(np.float64), axis=1), rtol=2e-7, atol=0)
    assert np.array_equal(norm == 0, ~force.any(axis=1))


def test_scan_matches_reference_on_random_counts(rt):
    rig = collide_rig(rt)
    counts = np.random.default_rng(1).integers(0, 4, rig.dims["cells"]).astype(np.int32)
    out = []
    for backend in (rt, NumpyBackend()):
        model, state = rig.model.clone(backend), rig.state.clone(backend)
        state.write("cell_count", counts)
        for kernel in ("collide_scan_blocks", "collide_scan_cells"):
            backend.launch("collide", kernel, rig.dims["scan_blocks"], rig.params, model, state)
        out.append((state.host("scan_block_sum"), state.host("cell_start")))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], start_offsets(counts, np.int64))


def test_gather_is_the_same_whatever_the_order_within_cells(rt):
    """The atomics fill each cell in any order; the fixed-point gather must not care: shuffle
    the entries inside every cell and gather again, bit for bit."""
    rig = collide_rig(rt)
    rig.collide()
    first = rig.state.host("particle_force_big")
    start, records = rig.state.host("cell_start"), rig.state.host("cell_wind")
    rng = np.random.default_rng(3)
    shuffled = records.copy()
    crowded = np.flatnonzero(np.diff(start) > 1)
    assert len(crowded) > 50
    for c in crowded:
        shuffled[start[c]:start[c + 1]] = rng.permutation(records[start[c]:start[c + 1]])
    assert not np.array_equal(shuffled, records)
    rig.state.write("cell_wind", shuffled)
    collide.gather(rig.model, rig.params, rig.state)
    np.testing.assert_array_equal(rig.state.host("particle_force_big"), first)


def test_paper_emission_runs_300_frames_within_the_pool(rt):
    """The paper's emission: 200 births a frame, splits of 2 and 1: 200 / 400 / 400 births a frame in steady state."""
    spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)])  # the default stages are the paper's
    field = Rig(rt, [spec])
    field.warm_up()
    stages = spec.stages
    expected = [200 * round(stages[0].lifetime * 24), 400 * round(stages[1].lifetime * 24),
                400 * round(stages[2].lifetime * 24)]
    for step in range(300 * 4):
        field.step(step)
        if step % 400 == 399:
            snap = field.snapshot()
            assert snap["dropped"] == 0 and snap["orphaned"] == 0
            assert np.bincount(snap["stage"], minlength=4)[1:].tolist() == expected
    assert field.plan.slot_count < 1.1 * sum(expected)  # the ring is sized to need, not a guess


def test_a_small_pool_drops_and_counts_births(rt):
    """With a capacity below the need, each stage's ring holds fewer batches: a batch whose ring
    slot is still alive is dropped whole and counted. Stage 1's live and dropped counts match a
    host model of the ring exactly; every stage stays within its slots; orphaned splits are counted."""
    spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)], capacity=20000)
    field = Rig(rt, [spec])
    assert field.plan.slot_count <= 20000
    field.warm_up()
    for step in range(96):
        field.step(step)
    snap, unborn = field.snapshot(), field.state.host("segment_unborn")
    seg = field.plan.segments[0]
    last = field.plan.warmup_steps + 95           # wind steps 0..last ran
    occupant = [None] * seg.batches                # birth step of each ring slot's batch
    alive_model = dropped_model = 0
    for b in range(last // 4 + 1):                 # stage-1 batch b is born at wind step 4b
        t, r = 4 * b, b % seg.batches
        if occupant[r] is not None and t < occupant[r] + seg.life + 1:  # still alive when births run
            dropped_model += seg.batch_size
        else:
            occupant[r] = t
    alive_model = sum(seg.batch_size for t in occupant if t is not None and last - t < seg.life)
    counts = np.bincount(snap["stage"], minlength=4)[1:]
    assert counts[0] == alive_model and unborn[0, 0] == dropped_model > 0
    for k, sg in enumerate(field.plan.segments):
        assert counts[k] <= sg.slots
    assert snap["orphaned"] > 0 and snap["dropped"] == unborn[:, 0].sum()


def test_stage_one_follows_a_curved_path(rt):
    spec = curved()
    spec.stages = [WindStageSpec(births=50, cone=2.0, lifetime=4.0)]
    spec.width = 0.0
    field = Rig(rt, [spec])
    field.warm_up()
    snap = field.snapshot()
    path = WindPath(np.array(spec.points, float))
    x = snap["positions"].astype(float)
    s = path.closest(x)
    off_path = np.linalg.norm(x - path.position(s), axis=1)
    chord = np.array(spec.points[-1]) - np.array(spec.points[0])
    rel = x - np.array(spec.points[0])
    off_chord = np.linalg.norm(rel - (rel @ chord)[:, None] * chord / (chord @ chord), axis=1)
    far = s > 0.3 * path.length
    assert far.sum() > 1000
    assert np.percentile(off_path[far], 90) < 2.0
    assert np.median(off_chord[far]) > 3.0  # the swept region bends: it is not the straight chord


def test_curved_wind_hits_particles_along_the_curve(rt):
    """F_big on a flat sheet of voxel particles at the path's height: the hit region follows the curve."""
    spec = curved()
    spec.stages = [WindStageSpec(births=40, cone=3.0, lifetime=6.0), WindStageSpec(births=2, split_age=1.0, cone=12.0, lifetime=2.0)]
    g = np.stack(np.meshgrid(np.arange(-2, 24, 0.25), [5.0], np.arange(-4, 24, 0.25), indexing="ij"), -1).reshape(-1, 3)
    P = len(g)
    field = Rig(rt, [spec], (np.array([[-5.0, 0, -5]]), np.array([[25.0, 10, 25]]), np.array([0.12], np.float32)),
                particles=(g.astype(np.float32), np.zeros((P, 3), np.float32), np.zeros(P, np.int32)))
    field.warm_up()
    field.collide()
    f = field.state.host("particle_force_big")
    hit = np.linalg.norm(f, axis=1) > 0
    path = WindPath(np.array(spec.points, float))
    near = np.linalg.norm(g - path.position(path.closest(g)), axis=1)
    assert hit.sum() > 200
    assert np.percentile(near[hit], 95) < 4.0
    # the corner the chord cuts (near (20, 5, 0) is on the path; (10, 5, 10) is on the chord only)
    assert not hit[np.linalg.norm(g - [9, 5, 11], axis=1) < 1.0].any()
    # the force points along the wind: downstream along the local tangent
    t = path.tangent(path.closest(g[hit]))
    assert np.mean(np.sum(f[hit] * t, axis=1) > 0) > 0.95


def test_collision_space_needs_too_many_cells_is_a_scene_error():
    spec = WindSpec(points=[(0, 5, 0), (3000, 5, 3000)], radius=0.01)
    with pytest.raises(SceneError, match=r"wind\[0\].radius: the collision space"):
        plan_winds([spec], DT, 4, 96, np.zeros((1, 3)), np.array([[3000.0, 10, 3000]]), np.array([0.1], np.float32))


def test_cells_cover_only_where_trees_are():
    """The grid covers the space clipped to the trees' boxes (plus reach and sway margin): a
    small forest under a long path gets a small grid, still covering every box."""
    spec = WindSpec(points=[(0, 5, 0), (200, 5, 0)])
    wide = plan_winds([spec], DT, 4, 96, np.array([[0.0, 0, -100]]), np.array([[200.0, 15, 100]]), np.array([0.1], np.float32))
    narrow = plan_winds([spec], DT, 4, 96, np.array([[90.0, 0, -5]]), np.array([[100.0, 15, 5]]), np.array([0.1], np.float32))
    assert narrow.cell_count < wide.cell_count / 50
    assert np.all(narrow.space_lo[0] <= [90 - 3, 0 - 3, -5 - 3]) and np.all(narrow.space_hi[0] >= [100 + 3, 15 + 3, 5 + 3])


def test_births_stay_within_their_cone(rt):
    """Every stage-1 direction (stored in the path's frame) on the device is a unit vector within
    its stage's cone about the tangent, and fills it (the reference's cone_local agrees)."""
    spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)], stages=[WindStageSpec(births=400, cone=10.0, lifetime=2.0)])
    field = Rig(rt, [spec])
    field.warm_up()
    alive = field.state.host("wind_birth") >= 0
    d = field.state.host("wind_dir")[alive]
    cos_cone = math.cos(math.radians(10))
    assert len(d) > 10000
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
    assert d[:, 2].min() >= cos_cone - 1e-6 and d[:, 2].min() < cos_cone + 0.002  # within, and up to the rim
    rng = np.random.default_rng(0)
    for a, b in rng.integers(0, 2**32, (200, 2), dtype=np.uint64):
        r = ref_wind.cone_local(np.array([a]), np.array([b]), cos_cone)[0]
        assert abs(np.linalg.norm(r) - 1) < 1e-6 and r[2] >= cos_cone - 1e-6


def test_paper_fidelity_lets_later_stages_fly_straight(rt):
    """Fidelity "paper" (section 4 as written): stage 1 follows the curve, later stages keep the
    world direction they split with, so on a curve they leave it; improved keeps them on it."""
    spec = curved()
    spec.stages = [WindStageSpec(births=40, cone=2.0, lifetime=6.0), WindStageSpec(births=2, split_age=1.0, cone=5.0, lifetime=3.0)]
    path = WindPath(np.array(spec.points, float))
    off = {}
    for paper in (False, True):
        field = Rig(rt, [spec], paper=paper)
        field.warm_up()
        snap = field.snapshot()
        x = snap["positions"][snap["stage"] == 2].astype(float)
        off[paper] = np.median(np.linalg.norm(x - path.position(path.closest(x)), axis=1))
        if paper:
            st = field.state
            alive = (st.host("wind_birth") >= 0) & (field.plan.slot_stage() == 1)
            v = st.host("wind_vel")[alive] / np.linalg.norm(st.host("wind_vel")[alive], axis=1, keepdims=True)
            np.testing.assert_allclose(v, st.host("wind_dir")[alive], atol=1e-5)  # world direction, never turned
    assert off[True] > 2 * off[False] and off[True] > 1.5


def test_paper_fidelity_reads_eq_6_literally():
    straight = WindPath(np.array([[0, 5, 0], [30, 5, 0]], float))
    lo, hi = collision_space(straight, a=2.0, b=1.0, tallest_box=14.0, literal=True)
    assert hi[2] - lo[2] == 0.0  # as written: no depth for a path along x
    np.testing.assert_allclose([lo[0], hi[0]], [-15, 45])


def test_gusts_vary_the_push_of_the_births_smoothly_and_deterministically(rt):
    t = np.arange(0, 600, 1 / 24)
    g = gust_factor(t, 0.3, 4.0, seed=1, wind=0)
    assert abs(np.std(g) - 0.3) < 0.05 and abs(np.mean(g) - 1) < 0.05 and g.min() >= 0.1
    assert np.array_equal(g, gust_factor(t, 0.3, 4.0, seed=1, wind=0))        # a function of time
    assert not np.array_equal(g, gust_factor(t, 0.3, 4.0, seed=1, wind=1))    # each wind its own
    assert np.sqrt(np.mean(np.diff(g) ** 2)) < 0.25 * np.std(g)               # correlated from frame to frame
    assert np.array_equal(gust_factor(t, 0.0, 4.0, 1, 0), np.ones_like(t))
    # in the pool: stage-1 particles carry the gust of their birth (1 without gusts, and in the
    # paper's model), later stages their parent's; their speeds stay the wind's, in [v0, v0 + jitter]
    for gust, paper in ((0.0, False), (0.4, False), (0.4, True)):
        spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)], gust=gust,
                        stages=[WindStageSpec(births=20, lifetime=8.0), WindStageSpec(births=2, split_age=0.5, lifetime=2.0)])
        field = Rig(rt, [spec], paper=paper)
        field.warm_up()
        birth, speed0, carried = (field.state.host(k) for k in ("wind_birth", "wind_speed0", "wind_gust"))
        stage = field.plan.slot_stage()
        first = (birth >= 0) & (stage == 0)
        assert speed0[first].min() >= 6.0 - 1e-4 and speed0[first].max() <= 7.0 + 1e-4
        want = gust_factor(birth[first] * DT, 0.0 if paper else gust, spec.gust_period, 5, 0)  # the Rig's seed, wind 0
        np.testing.assert_allclose(carried[first], want, rtol=1e-6)
        children = (birth >= 0) & (stage == 1)
        assert children.sum() > 100 and set(np.unique(carried[children])) <= set(np.unique(carried[birth >= 0]))
