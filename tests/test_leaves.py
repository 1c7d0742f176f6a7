"""Leaves stage: driver choice (SPEC §4 steps 1-2), weighted mass-spring + tie (step 3)."""
import numpy as np
import pytest

from clsway import ops
from clsway.reference import leaves as ref
from clsway.sim import leaf_substeps
from sim_helpers import host, small_sim


@pytest.fixture(scope="module", params=["improved", "paper"])
def sim(request):
    return small_sim(request.param)


def drive(sim, accel):
    rt, L = sim.rt, sim.leaves.count
    d_driver, d_drive = rt.to_device(np.zeros(L, np.int32)), rt.empty(L * 12)
    r_min = 0.0 if sim.paper else 0.25
    ops.leaves_drive(rt, L, r_min, sim.dev["leaves.tree"], sim.dev["leaves.start"], sim.dev["leaves.template_start"],
                     sim.dev["leaf_vertex_start"], sim.dev["leaf_vertices.start"], sim.dev["leaf_vertices.template_start"],
                     sim.dev["vertex_particle"], sim.dev["vertex_R"], sim.dev["particles.start"], sim.dev["tree_scale"],
                     sim.dev["tree_h"], rt.to_device(accel), d_driver, d_drive)
    return host(sim, d_driver, L, 0, np.int32), host(sim, d_drive, L)


def test_drive_matches_reference_and_picks_the_largest_force(sim):
    rng = np.random.default_rng(3)
    accel = rng.normal(size=(sim.particle_count, 3)).astype(np.float32)
    driver, force = drive(sim, accel)
    m = sim.model
    want_driver, want_force = ref.leaves_drive(0.0 if sim.paper else 0.25, m["leaves.tree"], m["leaves.start"],
                                               m["leaves.template_start"], m["leaf_vertex_start"],
                                               m["leaf_vertices.start"], m["leaf_vertices.template_start"],
                                               m["vertex_particle"], m["vertex_R"], m["particles.start"],
                                               m["tree_scale"], m["tree_h"], accel)
    np.testing.assert_array_equal(driver, want_driver)
    np.testing.assert_allclose(force, want_force, rtol=1e-5, atol=1e-5)
    # One driver per leaf, inside that leaf; its |F| is the largest of the leaf's.
    leaf_of = sim.topology.leaf_vertex_leaf
    assert np.all(leaf_of[driver] == np.arange(sim.leaves.count))


def test_paper_gives_no_force_at_R_zero_and_improved_clamps():
    from clsway.reference.branches import drive_gain
    assert drive_gain(np.array([0.0]), 0.1, 0.0)[0] == 0.0
    assert drive_gain(np.array([0.0]), 0.1, 0.25)[0] == pytest.approx(4.0)
    assert drive_gain(np.array([0.05]), 0.1, 0.25)[0] == pytest.approx(2.0)


def integrate(sim, pos, vel, driver, force, mats_prev, mats, dt=0.005, alpha=1.0, device=True):
    lv = sim.scene.leaves
    tie = 0.0 if sim.paper else lv.tie
    args = (dt, alpha, 0.01, lv.stiffness, lv.k_petiole, lv.k_tip, lv.damping, lv.d_petiole, lv.d_tip, tie)
    N = sim.leaf_vertex_count
    keys = ["leaf_vertices.tree", "leaf_vertices.start", "leaf_vertices.template_start", "leaves.start",
            "leaves.template_start", "bones.start", "vertex_leaf", "vertex_petiole", "leaf_bone",
            "spring_start", "spring_other", "spring_weight"]
    rest = host(sim, sim.leaf_rest, N)
    if device:
        rt = sim.rt
        out_p, out_v = rt.empty(N * 12), rt.empty(N * 12)
        up = rt.to_device
        ops.leaves_integrate(rt, N, *args, *[sim.dev[k] for k in keys], up(mats_prev), up(mats), sim.leaf_rest,
                             up(driver), up(force), up(pos), up(vel), out_p, out_v)
        return host(sim, out_p, N), host(sim, out_v, N)
    return ref.leaves_integrate(*args, *[sim.model[k] for k in keys], mats_prev, mats, rest, driver, force, pos, vel)


def identity(B):
    return np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32), (B, 1))


def test_integrate_matches_reference(sim):
    rng = np.random.default_rng(8)
    N, B = sim.leaf_vertex_count, sim.bones.count
    rest = host(sim, sim.leaf_rest, N)
    pos = rest + rng.normal(scale=0.005, size=(N, 3)).astype(np.float32)
    vel = rng.normal(scale=0.05, size=(N, 3)).astype(np.float32)
    driver, force = drive(sim, rng.normal(size=(sim.particle_count, 3)).astype(np.float32))
    mats = identity(B)
    mats[:, [3, 7, 11]] += rng.normal(scale=0.01, size=(B, 3)).astype(np.float32)
    got = integrate(sim, pos, vel, driver, force, identity(B), mats, alpha=0.5)
    want = integrate(sim, pos, vel, driver, force, identity(B), mats, alpha=0.5, device=False)
    # f32 kernel vs f64 reference: spring forces k0 * strain * length ~ 1e3 * 0.1 * 0.1 = 10 m/s^2.
    np.testing.assert_allclose(got[1], want[1], atol=2e-3)
    np.testing.assert_allclose(got[0], want[0], atol=2e-5)


def test_rest_is_an_equilibrium_of_the_springs(sim):
    N, B, L = sim.leaf_vertex_count, sim.bones.count, sim.leaves.count
    rest = host(sim, sim.leaf_rest, N)
    pos, vel = integrate(sim, rest, np.zeros_like(rest), -np.ones(L, np.int32), np.zeros((L, 3), np.float32),
                         identity(B), identity(B))
    # Rest lengths are measured on the same float32 rest pose: rest is an exact equilibrium.
    assert np.abs(vel).max() == 0 and np.abs(pos - rest).max() == 0


@pytest.mark.parametrize("k_petiole, k_tip, d_petiole, d_tip", [
    (1, 0.01, 1, 0.01), (1, 1, 1, 1), (0.01, 0.01, 0.01, 0.01), (0.01, 1, 0.01, 1), (1, 0.01, 0.01, 1), (0.01, 1, 1, 0.01)])
def test_stable_over_the_papers_whole_spring_range(k_petiole, k_tip, d_petiole, d_tip):
    """Every corner of k, D in [0.01, 1]: 2 s of strong noise, no NaN, no blow-up, leaves on."""
    import clsway
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(frames="1-48"),
                         leaves=clsway.LeafSpec(k_petiole=k_petiole, k_tip=k_tip, d_petiole=d_petiole, d_tip=d_tip),
                         noise=clsway.NoiseSpec(amplitude=8.0)).validate()
    s = clsway.Simulation(scene)
    frames = list(s.run(range(1, 49)))  # all yielded: no NaN (the watchdog would have raised)
    last = frames[-1]
    assert max(f.stats["max_speed_leaves"] for f in frames) < 20
    gap = np.linalg.norm(last.leaf_positions - s.topology.leaf_rest_positions, axis=1)
    assert np.percentile(gap, 99) < 0.5


def test_substeps_follow_the_stiffest_spring(conifer):
    import clsway
    soft = clsway.LeafSpec(stiffness=100.0, damping=1.0)
    stiff = clsway.LeafSpec(stiffness=20000.0)
    assert leaf_substeps(conifer, soft, 1 / 96) == 1
    assert leaf_substeps(conifer, stiff, 1 / 96) >= 4


def test_petiole_tie_follows_the_twig():
    """Move every bone by 2 cm in one step: in improved fidelity the petiole rows follow (the
    floppy tips slosh on, underdamped as the paper's D range makes them); in the paper's, nothing
    ties them."""
    for fidelity in ("improved", "paper"):
        sim = small_sim(fidelity)
        N, B, L = sim.leaf_vertex_count, sim.bones.count, sim.leaves.count
        rest = host(sim, sim.leaf_rest, N)
        shifted = identity(B)
        shifted[:, 3] += 0.02
        pos, vel = rest.copy(), np.zeros_like(rest)
        nodrive = -np.ones(L, np.int32), np.zeros((L, 3), np.float32)
        for k in range(80):
            prev = identity(B) if k == 0 else shifted
            pos, vel = integrate(sim, pos, vel, *nodrive, prev, shifted)
        pet = sim.model["vertex_petiole"] == 1  # one tree: template order is forest order
        error = pos[pet, 0] - rest[pet, 0] - 0.02
        if fidelity == "improved":
            assert abs(error.mean()) < 0.002 and np.abs(error).max() < 0.01
        else:
            assert np.abs(pos - rest).max() < 1e-5


@pytest.mark.parametrize("k_petiole, k_tip, d_petiole, d_tip", [(1, 0.01, 1, 0.01), (0.01, 0.01, 0.01, 0.01), (0.01, 1, 0.01, 1)])
def test_paper_fidelity_has_no_blow_up_over_the_spring_range(k_petiole, k_tip, d_petiole, d_tip):
    """The paper's own model at its k, D corners: leaves leave their twigs (as it reports), but
    nothing becomes NaN and nothing reaches the watchdog's speed limit."""
    import clsway
    scene = clsway.Scene(scene=clsway.SceneInfo(fidelity="paper"), trees=[clsway.TreeSpec(preset="conifer")],
                         time=clsway.TimeSpec(frames="1-48"),
                         leaves=clsway.LeafSpec(k_petiole=k_petiole, k_tip=k_tip, d_petiole=d_petiole, d_tip=d_tip)).validate()
    s = clsway.Simulation(scene)
    speeds = [f.stats["max_speed_leaves"] for f in s.run(range(1, 49))]
    assert max(speeds) < 0.5 * clsway.Simulation.SPEED_LIMIT
