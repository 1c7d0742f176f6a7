"""Every stage on every OpenCL device against the NumPy reference backend: the same stage
function, from the same seeded state, on both; then a whole step. Tolerances are stated per
field: float32 kernels against float64 references (lattice, branches, leaves) differ by a few
ulps of the largest intermediate; integer, fixed-point and bit-exact float paths must agree to
the bit."""
from dataclasses import replace

import numpy as np
import pytest

from clsway.reference import collide as ref_collide
from clsway.stages import branches, collide, lattice, leaves, noise, wind
from conftest import RUNTIMES
from sim_helpers import assert_fields_close, assert_mostly_close, on_both, perturb, small_sim


@pytest.fixture(scope="module", params=RUNTIMES, ids=[r.description for r in RUNTIMES])
def device(request):
    return request.param


@pytest.fixture(scope="module")
def sim(device):
    """A conifer with gusts and a wind through its crown, a few steps in."""
    s = small_sim(device=device, wind=True, gust=1.5)
    for _ in range(6):
        s.step()
    return s


@pytest.fixture(scope="module")
def paper_sim(device):
    s = small_sim("paper", device=device)
    for _ in range(2):
        s.step()
    return s


def test_noise_advance_is_bit_exact(sim):
    """White input from integer Philox words and power-of-two scaling, sections with FMA off:
    the kernel and NumPy agree to the last bit, for both banks."""
    perturb(sim.state, {"noise_state": 0.3, "gust_state": 0.3}, seed=1)
    for bank in ("noise", "gust"):
        device, reference = on_both(sim, noise.advance, 17, bank)
        state, value = ("noise_state", "noise_value") if bank == "noise" else ("gust_state", "gust_value")
        assert_fields_close(device, reference, {state: 0, value: 0})
        assert np.abs(device.host(value)).max() > 0.1


def test_noise_init_matches(sim):
    """The stationary start's Box-Muller normals use log/cos, whose last bits differ between libm
    and a device: 1e-5 of a unit-variance signal."""
    device, reference = on_both(sim, noise.init)
    assert_fields_close(device, reference, {"noise_state": 1e-5})


def test_wind_births_splits_and_motion_match(sim):
    """One step at a time from the device's state, over 2 frames: every stage's births (stage 1
    on the disc, splits of stage 2) and the motion of every slot."""
    plan = sim.wind_plan
    stages_born = set()
    for k in range(8):
        wind_step = sim.step_count + plan.warmup_steps + k
        stages_born |= {plan.segments[b["emit_segment"]].stage for b in wind.emit_batches(plan, wind_step)}
        device, reference = on_both(sim, lambda m, p, s: (wind.emit(m, p, s, plan, wind_step),
                                                          wind.advance(m, p, s, wind_step)))
        assert_fields_close(device, reference, {"wind_birth": 0, "segment_unborn": 0, "wind_pos": 2e-5,
                                                "wind_dir": 2e-6, "wind_speed0": 1e-5, "wind_arc": 2e-5, "wind_vel": 2e-5})
    assert stages_born == {0, 1}
    assert (sim.state.host("wind_birth") >= 0).sum() > 500


def test_binning_and_gather_match_exactly(sim):
    device, reference = on_both(sim, collide.bin_wind)
    assert_fields_close(device, reference, {"wind_cell": 0, "cell_near": 0, "cell_start": 0, "cell_count": 0,
                                            "scan_block_sum": 0})
    near = device.host("cell_near")
    assert 0 < near.sum() < len(near)  # some cells with no wind around: the gather's skip is exercised
    start, got, want = device.host("cell_start"), device.host("cell_wind"), reference.host("cell_wind")
    filled = start[-1]
    assert filled > 100
    for c in np.flatnonzero(np.diff(start)):  # within a cell the order is the atomics': rows as sets
        np.testing.assert_array_equal(np.unique(got[start[c]:start[c + 1]], axis=0),
                                      np.unique(want[start[c]:start[c + 1]], axis=0))
    device, reference = on_both(sim, collide.gather)
    assert_fields_close(device, reference, {"particle_force_big": 0, "tree_push": 0})  # fixed point: exact
    force = device.host("particle_force_big")
    assert np.count_nonzero(force.any(axis=1)) > 100


def test_gather_equals_brute_force(sim):
    """Against every (voxel particle, wind particle) pair, no bins: the binning loses no hit. On
    every particle that was hit and on 3,000 others."""
    collide.bin_wind(sim.model, sim.params, sim.state)
    collide.gather(sim.model, sim.params, sim.state)
    m, s = sim.model, sim.state
    force = s.host("particle_force_big")
    hit = np.flatnonzero(force.any(axis=1))
    pick = np.union1d(hit, np.random.default_rng(8).choice(sim.dims["particles"], 3000, replace=False))
    want = ref_collide.gather_brute_force(
        len(pick), sim.params.path_count, m.host("space_lo"), m.host("space_inv_edge"), m.host("space_dims"),
        m.host("path_radius"), m.host("path_coupling"), m.host("wind_path"), s.host("wind_birth"), s.host("wind_pos"),
        s.host("wind_vel"), m.host("particle_tree")[pick], m.host("tree_particle_radius"), s.host("particle_pos")[pick],
        s.host("particle_vel")[pick], path_drag=m.host("path_drag"), wind_gust=s.host("wind_gust"))
    assert len(hit) > 100 and np.count_nonzero(want.any(axis=1)) == len(hit)
    np.testing.assert_array_equal(force[pick], want)


def test_lattice_integrate_matches(sim):
    """Seeded displacements, velocities, wind force and noise; f32 kernel vs f64 reference: 1e-5 m
    and 2e-2 m/s^2 of accelerations (whose largest terms are k_link h ~ 50 m/s^2)."""
    perturb(sim.state, {"particle_pos": 0.02, "particle_vel": 0.3, "particle_force_big": 2.0, "noise_value": 1.0,
                        "gust_value": 1.0}, seed=2)
    device, reference = on_both(sim, lattice.integrate)
    assert_fields_close(device, reference, {"particle_pos": 1e-5, "particle_vel": 2e-3, "particle_accel": 2e-2})


def test_lattice_rest_link_matches(sim):
    """The nominal rest lengths' round-off on the rest pose: tiny (float32 round-off of h-sized
    differences), and the kernel's agrees with the float64 reference's to float32 round-off of h."""
    from clsway.reference import lattice as ref_lattice
    m = sim.model
    device = m.host("particle_rest_link")
    want = ref_lattice.link_sum(sim.dims["particles"], m.host("particle_tree"), m.host("tree_particle_start"),
                                m.host("tree_template_particle_start"), m.host("template_particle_neighbors"),
                                m.host("tree_h"), m.host("particle_rest"))
    h = float(m.host("tree_h").max())
    assert np.abs(want).max() < 3e-4 * h and np.abs(device).max() < 3e-4 * h
    np.testing.assert_allclose(device, want, rtol=0, atol=1e-5 * h)


def test_branches_drive_matches(sim):
    perturb(sim.state, {"particle_accel": 3.0, "particle_pos": 0.05, "tip_vel": 0.1}, seed=3)
    device, reference = on_both(sim, branches.drive)
    assert_fields_close(device, reference, {"tip_vel": 1e-4, "tip_target": 1e-5, "tip_home": 1e-5})
    # home is the rest tip carried by its particle's displacement: the tree deforms with its box
    m = sim.model
    p = m.host("tree_particle_start")[m.host("bone_tree")] + m.host("template_bone_tip_particle")
    moved = (device.host("particle_pos") - m.host("particle_rest"))[p]
    np.testing.assert_allclose(device.host("tip_home") - m.host("bone_rest_tail"), moved, atol=2e-5)


@pytest.mark.parametrize("fidelity", ["improved", "paper"])
def test_branches_solve_matches(sim, paper_sim, fidelity):
    """f32 world coordinates (~12 m) give a short bone's direction an error of eps32 * 12 m /
    length: tips and heads to 2e-4 m, velocities (= dx/dt) to 2e-2 m/s, rotations to 1e-3."""
    s = sim if fidelity == "improved" else paper_sim
    perturb(s.state, {"tip_target": 0.03}, seed=4)
    device, reference = on_both(s, branches.solve)
    assert_fields_close(device, reference, {"tip_pos": 2e-4, "bone_head": 2e-4, "tip_vel": 2e-2})
    g, w = device.host("bone_matrix").reshape(-1, 3, 4), reference.host("bone_matrix").reshape(-1, 3, 4)
    np.testing.assert_allclose(g[:, :, :3], w[:, :, :3], atol=1e-3)
    head0 = s.model.host("bone_rest_head")
    carry = lambda M: np.einsum("nij,nj->ni", M[:, :, :3], head0) + M[:, :, 3]
    np.testing.assert_allclose(carry(g), carry(w), atol=3e-4)


def test_branches_skin_matches(sim):
    """Matrices perturbed by 0.02: vertices ~20 m from the origin, f32: 4e-4 m."""
    perturb(sim.state, {"bone_matrix": 0.02}, seed=5)
    device, reference = on_both(sim, branches.skin)
    assert_fields_close(device, reference, {"branch_vertex_pos": 4e-4})


@pytest.mark.parametrize("fidelity", ["improved", "paper"])
def test_leaves_drive_matches(sim, paper_sim, fidelity):
    s = sim if fidelity == "improved" else paper_sim
    perturb(s.state, {"particle_accel": 1.0, "particle_force_big": 5.0}, seed=6)
    device, reference = on_both(s, leaves.drive, 1234)
    assert_fields_close(device, reference, {"leaf_driver": 0, "leaf_drive": (1e-4, 1e-6),  # float32 of forces up to 1e3
                                            "leaf_flutter": (1e-4, 1e-5), "leaf_flutter_twist": (1e-4, 1e-5)})
    driver = device.host("leaf_driver")
    assert np.all(s.topology.leaf_vertex_leaf[driver] == np.arange(len(driver)))  # one driver per leaf, its own
    flap = np.linalg.norm(device.host("leaf_flutter"), axis=1)
    if fidelity == "improved":  # flutter where the wind pushes; none in the paper's model
        assert np.count_nonzero(flap) > 0.9 * len(flap)
    else:
        assert not flap.any()


@pytest.mark.parametrize("fidelity", ["improved", "paper"])
def test_leaves_integrate_matches(sim, paper_sim, fidelity):
    """Spring forces k0 * strain * length ~ 1e3 * 0.1 * 0.1 = 10 m/s^2: velocities to 2e-3 m/s,
    positions to 2e-5 m, over the step's leaf substeps."""
    s = sim if fidelity == "improved" else paper_sim
    perturb(s.state, {"leaf_vertex_pos": 0.005, "leaf_vertex_vel": 0.05, "bone_matrix": 0.002, "leaf_flutter": 20.0,
                      "leaf_flutter_twist": 20.0}, seed=7)
    springs_only = lambda m, p, st: leaves.integrate(m, replace(p, leaf_strain_limit=0.0, leaf_petiole_slack=-1.0), st)
    device, reference = on_both(s, springs_only)
    assert_fields_close(device, reference, {"leaf_vertex_pos": 2e-5, "leaf_vertex_vel": 2e-3})


def test_leaves_step_the_same_as_lanes_and_one_by_one(sim):
    """8 leaves of one topology step as vector lanes (tree_leaf_lanes), others leaf by leaf: the
    same operations in the same order, so the same bits, with the limiter and without."""
    assert sim.model.host("tree_leaf_lanes").all()  # generated leaves share one grid
    perturb(sim.state, {"leaf_vertex_pos": 0.005, "leaf_vertex_vel": 0.05, "bone_matrix": 0.002}, seed=8)
    backend = sim.model.backend
    for params in (sim.params, replace(sim.params, leaf_strain_limit=0.0, leaf_petiole_slack=-1.0)):
        got = {}
        for lanes in (1, 0):
            model, state = sim.model.clone(backend), sim.state.clone(backend)
            model.write("tree_leaf_lanes", np.full(sim.dims["trees"], lanes, np.uint8))
            leaves.integrate(model, params, state)
            got[lanes] = state.host("leaf_vertex_pos"), state.host("leaf_vertex_vel")
        for a, b in zip(got[1], got[0]):
            np.testing.assert_array_equal(a, b)
        assert np.abs(got[1][0] - sim.state.host("leaf_vertex_pos")).max() > 1e-4  # they moved


def test_leaves_integrate_with_the_limiter_matches(sim):
    """The substeps with the limiter after each (see test_leaves_limit_matches for the tolerance):
    a flip carried through the later substeps has moved one leaf's vertices by up to 5 mm."""
    perturb(sim.state, {"leaf_vertex_pos": 0.005, "leaf_vertex_vel": 0.05, "bone_matrix": 0.002}, seed=7)
    device, reference = on_both(sim, leaves.integrate)
    assert_mostly_close(device.host("leaf_vertex_pos"), reference.host("leaf_vertex_pos"), 1e-4, 1e-2)


def test_a_whole_step_matches(sim):
    """Simulation.step on the device and on the NumPy backend from the same state, 2 steps."""
    from clsway import Simulation
    reference = Simulation(sim.scene, device="numpy")
    reference.restore(sim.checkpoint())
    flipped = np.zeros(sim.dims["particles"], bool)
    for _ in range(2):
        sim.step()
        reference.step()
        got, want = sim.state.host("particle_force_big"), reference.state.host("particle_force_big")
        # a hit is a threshold on a distance: positions that differ by ulps may flip a few
        differ = np.abs(got - want).max(axis=1) >= 1e-3
        assert np.mean(differ) < 0.01
        flipped |= differ
    sim.skin()  # once a frame in a run
    reference.skin()
    assert_fields_close(sim.state, reference.state, {"tip_pos": 1e-3, "branch_vertex_pos": 1e-3,
                                                    "wind_pos": 1e-4, "wind_birth": 0})
    # every particle whose wind force agreed in both steps to 1e-4 m; a flipped one is F_big dt^2 off
    pos, ref_pos = sim.state.host("particle_pos"), reference.state.host("particle_pos")
    np.testing.assert_allclose(pos[~flipped], ref_pos[~flipped], rtol=0, atol=1e-4)
    # at dt = 1/72 s (3 substeps) a limiter projection that flips moves its leaf up to 2 cm in the
    # two steps (0.14% of the vertices over 1 mm; at 1/96 s under 0.1% and 2 cm)
    assert_mostly_close(sim.state.host("leaf_vertex_pos"), reference.state.host("leaf_vertex_pos"), 1e-3, 3e-2, share=3e-3)


def test_leaves_limit_matches(sim):
    """Leaves stretched and squashed by seeded noise (edge strain p99 10: needles of a few mm
    moved by 1 cm), twigs moved: the limiter's Gauss-Seidel passes in the kernel's order, float32
    against float64 (thresholds: see assert_mostly_close). One call (up to 32 passes) takes p99
    from 10 to about 0.05, the median to the limit: crumpled at random, some leaves need more."""
    perturb(sim.state, {"leaf_vertex_pos": 0.01, "leaf_vertex_vel": 0.05, "bone_matrix": 0.002}, seed=9)
    dt = sim.params.dt / sim.params.leaf_substeps
    from clsway import measure
    before = measure.edge_strain(sim.topology, sim.state.host("leaf_vertex_pos"))
    device, reference = on_both(sim, leaves.limit, dt, 0.5)
    assert_mostly_close(device.host("leaf_vertex_pos"), reference.host("leaf_vertex_pos"), 1e-4, 2e-2)
    assert_mostly_close(device.host("leaf_vertex_vel") * dt, reference.host("leaf_vertex_vel") * dt, 1e-4, 2e-2)
    after = measure.edge_strain(sim.topology, device.host("leaf_vertex_pos"))
    assert np.percentile(before, 99) > 5 and np.percentile(after, 99) < 0.1 and np.median(after) < 0.031
