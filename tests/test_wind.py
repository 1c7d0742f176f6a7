"""Wind particles and collisions (SPEC §6): kernels against their NumPy references, then the pool's
invariants and the shape of the wind."""
import math

import numpy as np
import pytest

from clsway import ops
from clsway.reference import collide as ref_collide
from clsway.reference import wind as ref_wind
from clsway.scene import WindSpec, WindStageSpec
from clsway.wind import WindField, WindPath, collision_space, plan_winds

DT = 1 / 96
NO_TREES = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.float32))


def small_stages():
    return [WindStageSpec(births=12, cone=4.0, lifetime=0.5), WindStageSpec(births=3, split_age=0.1, cone=15.0, lifetime=0.3),
            WindStageSpec(births=1, split_age=0.1, cone=25.0, decay=2.0, lifetime=0.2)]


def make_field(rt, winds, boxes=NO_TREES, seed=5, paper=False):
    plan = plan_winds(winds, DT, 4, 96, *boxes, paper=paper)
    return WindField(rt, plan, winds, seed, DT)


def curved():
    return WindSpec(points=[(0, 5, 0), (10, 5, 0), (20, 5, 10), (20, 5, 20)], stages=small_stages())


@pytest.mark.parametrize("paper", [False, True], ids=["improved", "paper"])
def test_emit_matches_reference(rt, paper):
    field = make_field(rt, [curved(), WindSpec(points=[(0, 3, 30), (-10, 4, 30)], stages=small_stages()[:2])], paper=paper)
    m, checked = field.model, set()
    for step in range(60):
        batches = field.emit_batches(step)
        if batches:
            h = field.state()
            buffers = [m["segment_wind"], m["segment_stage"], m["segment_decay"], m["segment_follow"], m["path_start"],
                       m["path_spacing"], m["path_pos"], m["path_tangent"]]
            expected = h
            for args in batches:  # launches of one step touch different segments: apply in turn
                out = ref_wind.wind_emit(*args, *buffers, expected["birth"], expected["pos"], expected["dir"],
                                         expected["speed0"], expected["arc"], expected["unborn"])
                expected = dict(zip(["birth", "pos", "dir", "speed0", "arc", "unborn"], out))
                checked.add(int(m["segment_stage"][args[2]]))
            for args in batches:
                d = field.dev
                ops.wind_emit(rt, *args, d["segment_wind"], d["segment_stage"], d["segment_decay"], d["segment_follow"],
                              d["path_start"], d["path_spacing"], d["path_pos"], d["path_tangent"], field.birth, field.pos,
                              field.dir, field.speed0, field.arc, field.unborn)
            got = field.state()
            np.testing.assert_array_equal(got["birth"], expected["birth"])
            np.testing.assert_array_equal(got["unborn"], expected["unborn"])
            np.testing.assert_allclose(got["pos"], expected["pos"], atol=2e-5)
            np.testing.assert_allclose(got["dir"], expected["dir"], atol=2e-6)
            np.testing.assert_allclose(got["speed0"], expected["speed0"], rtol=1e-6)
        ops.wind_advance(rt, field.plan.slot_count, step, DT, *(field.dev[k] for k in (
            "segment_wind", "segment_decay", "segment_life", "segment_follow", "slot_segment", "path_start",
            "path_spacing", "path_tangent")), field.birth, field.pos, field.dir, field.speed0, field.arc, field.vel)
    assert checked == {0, 1, 2}  # births and both kinds of split were compared


@pytest.mark.parametrize("paper", [False, True], ids=["improved", "paper"])
def test_advance_matches_reference(rt, paper):
    field = make_field(rt, [curved()], paper=paper)
    for step in range(-field.plan.warmup_steps, 7):
        field.emit_and_advance(step)
    h, m = field.state(), field.model
    assert (h["birth"] >= 0).sum() > 100
    step = 7 + field.plan.warmup_steps
    args = [m[k] for k in ("segment_wind", "segment_decay", "segment_life", "segment_follow", "slot_segment",
                           "path_start", "path_spacing", "path_tangent")]
    birth, pos, arc, vel = ref_wind.wind_advance(field.plan.slot_count, step, DT, *args, h["birth"], h["pos"], h["dir"],
                                                 h["speed0"], h["arc"])
    ops.wind_advance(rt, field.plan.slot_count, step, DT, *(field.dev[k] for k in (
        "segment_wind", "segment_decay", "segment_life", "segment_follow", "slot_segment", "path_start",
        "path_spacing", "path_tangent")), field.birth, field.pos, field.dir, field.speed0, field.arc, field.vel)
    got = field.state()
    assert (got["birth"] != h["birth"]).sum() > 0  # some died this step
    np.testing.assert_array_equal(got["birth"], birth)
    np.testing.assert_allclose(got["pos"], pos, atol=2e-5)
    np.testing.assert_allclose(got["arc"], arc, atol=2e-5)
    np.testing.assert_allclose(got["vel"], vel, atol=2e-5)


def collide_setup(rt, n_wind=3000, n_particles=4000, seed=2):
    """Seeded random wind and voxel particles in and around one straight wind's collision space."""
    rng = np.random.default_rng(seed)
    boxes = (np.array([[-2.0, 0, -2], [6, 0, -2]]), np.array([[2.0, 8, 2], [10, 10, 2]]), np.array([0.1, 0.14], np.float32))
    field = make_field(rt, [WindSpec(points=[(0, 4, 0), (8, 4, 0)], radius=0.3, coupling=0.7)], boxes)
    N = field.plan.slot_count
    lo, hi = field.plan.space_lo[0], field.plan.space_hi[0]
    wind_pos = rng.uniform(lo - 1, hi + 1, (N, 3)).astype(np.float32)  # some outside the space
    wind_pos[: N - n_wind] = rng.uniform(lo, lo + 3, (N - n_wind, 3))  # a dense clump
    birth = np.where(rng.random(N) < 0.8, 3, -1).astype(np.int32)
    wind_vel = rng.normal(0, 5, (N, 3)).astype(np.float32)
    particle_pos = rng.uniform(lo - 0.5, lo + 3.5, (n_particles, 3)).astype(np.float32)
    particle_vel = rng.normal(0, 0.5, (n_particles, 3)).astype(np.float32)
    tree = rng.integers(0, 2, n_particles).astype(np.int32)
    field.birth, field.pos, field.vel = rt.to_device(birth), rt.to_device(wind_pos), rt.to_device(wind_vel)
    return field, dict(birth=birth, wind_pos=wind_pos, wind_vel=wind_vel, particle_pos=particle_pos,
                       particle_vel=particle_vel, tree=tree, tree_h=boxes[2])


def test_collide_matches_reference(rt):
    field, h = collide_setup(rt)
    m, N, C = field.model, field.plan.slot_count, field.plan.cell_count
    wind_cell, count, occupied = ref_collide.collide_count(N, m["slot_wind"], m["space_lo"], m["space_inv_edge"],
                                                           m["space_dims"], m["space_cell_start"], m["space_block_dims"],
                                                           m["space_block_start"], h["birth"], h["wind_pos"], C,
                                                           field.block_count)
    assert 0 < occupied.sum() < len(occupied)  # some blocks empty: the gather's skip is exercised
    start = ref_collide.collide_scan_cells(field.blocks, C, field.block_size, count, None)
    force = ref_collide.collide_gather(len(h["tree"]), 1, m["space_lo"], m["space_inv_edge"], m["space_dims"],
                                       m["space_cell_start"], m["radius"], m["coupling"], m["slot_wind"], h["birth"],
                                       h["wind_pos"], h["wind_vel"], h["tree"], h["tree_h"], h["particle_pos"],
                                       h["particle_vel"])
    assert 0 < (wind_cell >= 0).sum() < (h["birth"] >= 0).sum()  # outside particles are not binned
    assert np.count_nonzero(force.any(axis=1)) > 500
    P = len(h["tree"])
    dev_force = rt.zeros(P * 12)
    field.collide(P, rt.to_device(h["tree"]), rt.to_device(h["tree_h"]), rt.to_device(h["particle_pos"]),
                  rt.to_device(h["particle_vel"]), dev_force)
    np.testing.assert_array_equal(rt.to_host(field.cell, (N,), np.int32), wind_cell)
    np.testing.assert_array_equal(rt.to_host(field.block_occupied, (field.block_count,), np.int32), occupied)
    np.testing.assert_array_equal(rt.to_host(field.cell_start, (C + 1,), np.int32), start)
    np.testing.assert_array_equal(rt.to_host(field.cell_count, (C,), np.int32), 0)  # the scatter empties the counts
    entries = rt.to_host(field.cell_entry, (N,), np.int32)[: start[-1]]
    expected = ref_collide.collide_scatter(N, wind_cell, start, count)
    for c in np.flatnonzero(np.diff(start)):
        assert sorted(entries[start[c]:start[c + 1]]) == sorted(expected[start[c]:start[c + 1]])
    np.testing.assert_array_equal(rt.to_host(dev_force, (P, 3), np.float32), force)  # fixed-point: exact


def test_scan_blocks_match_reference(rt):
    field, h = collide_setup(rt)
    C = field.plan.cell_count
    counts = np.random.default_rng(1).integers(0, 4, C).astype(np.int32)
    block_sum = rt.empty(field.blocks * 4)
    ops.collide_scan_blocks(rt, field.blocks, C, field.block_size, rt.to_device(counts), block_sum)
    np.testing.assert_array_equal(rt.to_host(block_sum, (field.blocks,), np.int32),
                                  ref_collide.collide_scan_blocks(field.blocks, C, field.block_size, counts))


def test_gather_is_the_same_whatever_the_order_within_cells(rt):
    """The atomics fill each cell in any order; the fixed-point gather must not care: shuffle
    the entries inside every cell and gather again, bit for bit."""
    field, h = collide_setup(rt)
    P, N, C = len(h["tree"]), field.plan.slot_count, field.plan.cell_count
    args = (rt.to_device(h["tree"]), rt.to_device(h["tree_h"]), rt.to_device(h["particle_pos"]),
            rt.to_device(h["particle_vel"]))
    force = rt.zeros(P * 12)
    field.collide(P, *args, force)
    first = rt.to_host(force, (P, 3), np.float32)
    start = rt.to_host(field.cell_start, (C + 1,), np.int32)
    entry = rt.to_host(field.cell_entry, (N,), np.int32)
    rng = np.random.default_rng(3)
    shuffled = entry.copy()
    crowded = np.flatnonzero(np.diff(start) > 1)
    assert len(crowded) > 50
    for c in crowded:
        shuffled[start[c]:start[c + 1]] = rng.permutation(entry[start[c]:start[c + 1]])
    assert not np.array_equal(shuffled, entry)
    rt.to_device_into(shuffled, field.cell_entry)
    d = field.dev
    again = rt.zeros(P * 12)
    ops.collide_gather(rt, P, 1, d["space_lo"], d["space_inv_edge"], d["space_dims"], d["space_cell_start"], d["radius"],
                       d["coupling"], d["space_block_dims"], d["space_block_start"], field.block_occupied,
                       field.cell_start, field.cell_entry, field.pos, field.vel, *args, again)
    np.testing.assert_array_equal(rt.to_host(again, (P, 3), np.float32), first)


def test_paper_emission_runs_300_frames_within_the_pool(rt):
    """SPEC §6.1: 200 births a frame, splits of 2 and 1: 200 / 400 / 400 births a frame in steady state."""
    spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)])  # the default stages are the paper's
    field = make_field(rt, [spec])
    field.warm_up()
    stages = spec.stages
    expected = [200 * round(stages[0].lifetime * 24), 400 * round(stages[1].lifetime * 24),
                400 * round(stages[2].lifetime * 24)]
    for step in range(300 * 4):
        field.emit_and_advance(step)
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
    field = make_field(rt, [spec])
    assert field.plan.slot_count <= 20000
    field.warm_up()
    for step in range(96):
        field.emit_and_advance(step)
    snap, h = field.snapshot(), field.state()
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
    assert counts[0] == alive_model and h["unborn"][0] == dropped_model > 0
    for k, sg in enumerate(field.plan.segments):
        assert counts[k] <= sg.slots
    assert snap["orphaned"] > 0 and snap["dropped"] == h["unborn"][0::2].sum()


def test_stage_one_follows_a_curved_path(rt):
    spec = curved()
    spec.stages = [WindStageSpec(births=50, cone=2.0, lifetime=4.0)]
    spec.width = 0.0
    field = make_field(rt, [spec])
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
    field = make_field(rt, [spec], (np.array([[-5.0, 0, -5]]), np.array([[25.0, 10, 25]]), np.array([0.12], np.float32)))
    field.warm_up()
    g = np.stack(np.meshgrid(np.arange(-2, 24, 0.25), [5.0], np.arange(-4, 24, 0.25), indexing="ij"), -1).reshape(-1, 3)
    P = len(g)
    force = rt.zeros(P * 12)
    field.collide(P, rt.to_device(np.zeros(P, np.int32)), rt.to_device(np.array([0.12], np.float32)),
                  rt.to_device(g.astype(np.float32)), rt.zeros(P * 12), force)
    f = rt.to_host(force, (P, 3), np.float32)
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
    from clsway.scene import SceneError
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


def test_cone_directions_stay_within_the_cone():
    cos_cone = math.cos(math.radians(10))
    rng = np.random.default_rng(0)
    for a, b in rng.integers(0, 2**32, (200, 2), dtype=np.uint64):
        d = ref_wind.cone_local(int(a), int(b), cos_cone)
        assert abs(np.linalg.norm(d) - 1) < 1e-6 and d[2] >= cos_cone - 1e-6


def test_paper_fidelity_lets_later_stages_fly_straight(rt):
    """Fidelity "paper" (SPEC §6.1 as written): stage 1 follows the curve, later stages keep the
    world direction they split with, so on a curve they leave it; improved keeps them on it."""
    spec = curved()
    spec.stages = [WindStageSpec(births=40, cone=2.0, lifetime=6.0), WindStageSpec(births=2, split_age=1.0, cone=5.0, lifetime=3.0)]
    path = WindPath(np.array(spec.points, float))
    off = {}
    for paper in (False, True):
        field = make_field(rt, [spec], paper=paper)
        field.warm_up()
        snap = field.snapshot()
        x = snap["positions"][snap["stage"] == 2].astype(float)
        off[paper] = np.median(np.linalg.norm(x - path.position(path.closest(x)), axis=1))
        if paper:
            h = field.state()
            alive = (h["birth"] >= 0) & (field.slot_stage == 1)
            v = h["vel"][alive] / np.linalg.norm(h["vel"][alive], axis=1, keepdims=True)
            np.testing.assert_allclose(v, h["dir"][alive], atol=1e-5)  # world direction, never turned
    assert off[True] > 2 * off[False] and off[True] > 1.5


def test_paper_fidelity_reads_eq_6_literally():
    straight = WindPath(np.array([[0, 5, 0], [30, 5, 0]], float))
    lo, hi = collision_space(straight, a=2.0, b=1.0, tallest_box=14.0, literal=True)
    assert hi[2] - lo[2] == 0.0  # as written: no depth for a path along x
    np.testing.assert_allclose([lo[0], hi[0]], [-15, 45])


def test_gusts_vary_the_birth_speed_smoothly_and_deterministically(rt):
    from clsway.wind import gust_factor
    t = np.arange(0, 600, 1 / 24)
    g = gust_factor(t, 0.3, 4.0, seed=1, wind=0)
    assert abs(np.std(g) - 0.3) < 0.05 and abs(np.mean(g) - 1) < 0.05 and g.min() >= 0.1
    assert np.array_equal(g, gust_factor(t, 0.3, 4.0, seed=1, wind=0))        # a function of time
    assert not np.array_equal(g, gust_factor(t, 0.3, 4.0, seed=1, wind=1))    # each wind its own
    assert np.abs(np.diff(g)).max() < 0.1                                     # smooth from frame to frame
    assert np.array_equal(gust_factor(t, 0.0, 4.0, 1, 0), np.ones_like(t))
    # in the pool: stage-1 birth speeds follow the gusts; without gusts they stay in [v0, v0 + jitter]
    for gust in (0.0, 0.4):
        spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)], gust=gust, stages=[WindStageSpec(births=20, lifetime=8.0)])
        field = make_field(rt, [spec])
        field.warm_up()
        h = field.state()
        alive = h["birth"] >= 0
        factor = gust_factor(h["birth"][alive] * DT, gust, spec.gust_period, 5, 0)  # make_field's seed, wind 0
        v0 = h["speed0"][alive] / factor  # the gust scales speed and jitter alike: back to 6 + U(0, 1)
        assert v0.min() >= 6.0 - 1e-4 and v0.max() <= 7.0 + 1e-4
        if gust:
            assert h["speed0"][alive].std() > 0.2 * 6.0  # and the gusts are really there
