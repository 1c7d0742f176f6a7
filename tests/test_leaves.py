"""Leaves: the driver (paper section 2.3, steps 1-2), the weighted mass-spring model, the petiole
tie (step 3), and in improved fidelity the strain limiter and the petiole clamp. (Kernels against
their references: tests/test_stages.py.)"""
from dataclasses import replace

import numpy as np
import pytest

import clsway
from clsway import measure
from clsway.reference.branches import drive_gain
from clsway.stages import leaves
from clsway.stages.leaves import leaf_substeps
from conftest import RUNTIMES
from sim_helpers import IDENTITY, small_sim


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_paper_gives_no_force_at_R_zero_and_improved_clamps(device):
    """A leaf whose every vertex sits on its voxel particle (R = 0): the paper's F = a/R is 0
    there, the improved fidelity clamps R at r_min h (F = a / r_min, 4 a at 0.25); a vertex at
    R = h/2 gets 2 a either way. On the kernel, and in the reference's helper."""
    assert drive_gain(np.array([0.0]), 0.1, 0.0)[0] == 0.0
    assert drive_gain(np.array([0.0]), 0.1, 0.25)[0] == pytest.approx(4.0)
    for fidelity, want_zero in (("paper", 0.0), ("improved", 4.0)):
        sim = small_sim(fidelity, device=device)
        m = sim.model
        h = float(m.host("tree_h")[0] / m.host("tree_scale")[0])  # the template's voxel edge (R is stored unscaled)
        R = m.host("template_leaf_vertex_R")
        start = m.host("template_leaf_vertex_start")
        R[start[0]:start[1]] = 0.0                 # leaf 0: every vertex on its particle
        R[start[1]:start[2]] = 0.5 * h             # leaf 1: every vertex half a voxel away
        m.write("template_leaf_vertex_R", R)
        accel = np.zeros((sim.dims["particles"], 3), np.float32)
        particles = m.host("template_leaf_vertex_particle")[start[0]:start[2]]
        accel[particles] = [0.0, 1.0, 0.0]
        sim.state.write("particle_accel", accel)
        leaves.drive(m, sim.params, sim.state, 0)
        drive = sim.state.host("leaf_drive")
        assert drive[0, 1] == pytest.approx(want_zero, rel=1e-6), fidelity
        assert drive[1, 1] == pytest.approx(2.0, rel=1e-6), fidelity


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_rest_is_an_equilibrium_of_the_springs(device):
    sim = small_sim(device=device)
    rest = sim.model.host("leaf_vertex_rest")
    leaves.integrate(sim.model, sim.params, sim.state)
    # Rest lengths are measured on the same float32 rest pose: rest is an exact equilibrium.
    assert np.abs(sim.state.host("leaf_vertex_vel")).max() == 0
    assert np.abs(sim.state.host("leaf_vertex_pos") - rest).max() == 0


CORNERS = [(1, 0.01, 1, 0.01), (1, 1, 1, 1), (0.01, 0.01, 0.01, 0.01), (0.01, 1, 0.01, 1), (1, 0.01, 0.01, 1),
           (0.01, 1, 1, 0.01)]


@pytest.mark.parametrize("corner", CORNERS, ids=[str(c) for c in CORNERS])
def test_the_papers_whole_spring_range_keeps_leaves_whole_and_on(corner):
    """Every corner of k, D in [0.01, 1]: 1 s of strong noise (twice the default), no NaN (every
    frame yielded), and in every frame the leaves keep their shape (triangle edge strain p99 at
    most 5%, max at most 20%) and stay on their twigs (petiole gap at most 2 mm), while they move.
    (Before the limiter, at these corners: p99 0.14-9.5, petiole gaps 1.2-9.3 cm.)"""
    k_petiole, k_tip, d_petiole, d_tip = corner
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(frames="1-24"),
                         leaves=clsway.LeafSpec(k_petiole=k_petiole, k_tip=k_tip, d_petiole=d_petiole, d_tip=d_tip),
                         noise=clsway.NoiseSpec(amplitude=8.0)).validate()
    s = clsway.Simulation(scene)
    edges = measure.triangle_edges(s.topology)
    for f in s.run(range(1, 25)):
        strain = measure.edge_strain(s.topology, f.leaf_positions, edges)
        assert np.percentile(strain, 99) <= 0.05 and strain.max() <= 0.2, (f.index, np.percentile(strain, 99), strain.max())
        assert measure.petiole_gap(s).max() <= 0.002, f.index
    moved = np.linalg.norm(f.leaf_positions - s.topology.leaf_rest_positions, axis=1)
    assert np.sqrt((moved ** 2).mean()) > 1e-3


def test_substeps_follow_the_stiffest_spring(conifer):
    soft = clsway.LeafSpec(stiffness=100.0, damping=1.0)
    stiff = clsway.LeafSpec(stiffness=20000.0)
    assert leaf_substeps(conifer, soft, 1 / 96) == 1
    assert leaf_substeps(conifer, stiff, 1 / 96) >= 4


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_substeps_are_stable_with_margin_and_fewer_are_not(device):
    """Stiff leaves (k0 = 20,000) shaken at random by 2 mm, then left to their springs, dampers
    and tie (no drive, no limiter, twigs still) for 80 steps: at the substeps leaf_substeps gives
    them their motion dies down (RMS speed a fifth of the first steps'; a shaken leaf may settle
    folded: no bending stiffness); at half of those (the stiffest mode past semi-implicit Euler's
    edge) they blow up. The bound is safe, and within 2x of where stepping really fails (summing
    each vertex's springs instead asked for 6 here, and 3 is stable)."""
    sim = small_sim(device=device, stiffness=20000.0, strain_limit=0.0)
    n = sim.params.leaf_substeps
    assert n >= 4
    s, rest = sim.state, sim.model.host("leaf_vertex_rest")
    s.write("leaf_driver", -np.ones(sim.dims["leaves"], np.int32))
    speeds = {}
    for substeps in (n, n // 2):
        s.write("leaf_vertex_pos", (rest + np.random.default_rng(3).normal(scale=2e-3, size=rest.shape)).astype(np.float32))
        s.write("leaf_vertex_vel", np.zeros_like(rest))
        params = replace(sim.params, leaf_substeps=substeps, leaf_petiole_slack=-1.0)
        speeds[substeps] = []
        for _ in range(80):
            leaves.integrate(sim.model, params, s)
            with np.errstate(over="ignore", invalid="ignore"):
                speeds[substeps].append(float(np.sqrt((s.host("leaf_vertex_vel").astype(np.float64) ** 2).mean())))
    assert max(speeds[n][-10:]) < 0.2 * max(speeds[n][:10]), speeds[n]
    assert not np.isfinite(speeds[n // 2][-1]) or speeds[n // 2][-1] > 1e3


def test_leaves_step_as_lanes_only_when_they_share_one_topology():
    """A generated tree's leaves share one grid; one spring weight changed, or leaves larger than
    the lanes' private arrays, and the kernel steps them leaf by leaf."""
    from clsway.constants import LEAF_LANE_VERTICES
    from clsway.stages.leaves import leaves_uniform
    from clsway.trees.weber_penn import generate
    tree = generate("conifer", seed=2)
    assert leaves_uniform(tree)
    weight = tree.spring_weight.copy()
    weight[-1] += 0.01
    assert not leaves_uniform(replace(tree, spring_weight=weight))
    big = generate("conifer", seed=2, leaf_grid=(5, 4))
    assert 5 * 4 > LEAF_LANE_VERTICES and not leaves_uniform(big)


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_petiole_tie_follows_the_twig(device):
    """Move every bone by 2 cm in one step: with the spring tie alone (the limiter's clamp off)
    the petiole rows follow (the floppy tips slosh on, underdamped as the paper's D range makes
    them); in the paper's model nothing ties them."""
    for fidelity in ("improved", "paper"):
        sim = small_sim(fidelity, device=device, strain_limit=0.0)
        s, B = sim.state, sim.dims["bones"]
        rest = sim.model.host("leaf_vertex_rest")
        shifted = np.tile(IDENTITY, (B, 1))
        shifted[:, 3] += 0.02
        s.write("leaf_driver", -np.ones(sim.dims["leaves"], np.int32))  # no drive: the tie alone
        params = replace(sim.params, leaf_substeps=1, dt=0.005, leaf_petiole_slack=-1.0)
        for k in range(80):
            s.write("bone_matrix", shifted)
            s.write("bone_matrix", np.tile(IDENTITY, (B, 1)) if k == 0 else shifted, back=True)
            leaves.integrate(sim.model, params, s)
        pet = sim.topology.leaf_vertex_petiole == 1
        error = s.host("leaf_vertex_pos")[pet, 0] - rest[pet, 0] - 0.02
        if fidelity == "improved":
            assert abs(error.mean()) < 0.002 and np.abs(error).max() < 0.01
        else:
            assert np.abs(s.host("leaf_vertex_pos") - rest).max() < 1e-5


# the paper's own model (no tie, no limiter, F = 0 at R = 0): leaves leave their twigs, as it
# reports (gaps measured after 24 frames: 0.40, 0.52, 0.44 m)
PAPER = {(1, 0.01, 1, 0.01): 0.2, (0.01, 0.01, 0.01, 0.01): 0.2, (0.01, 1, 0.01, 1): 0.2}


@pytest.mark.parametrize("corner", list(PAPER), ids=[str(c) for c in PAPER])
def test_paper_fidelity_has_no_blow_up_and_leaves_leave_their_twigs(corner):
    """The paper's own model at its k, D corners: nothing becomes NaN, speeds stay far below the
    watchdog's limit, and the petiole gap grows past what the tie allows (the paper's artifact)."""
    k_petiole, k_tip, d_petiole, d_tip = corner
    scene = clsway.Scene(scene=clsway.SceneInfo(fidelity="paper"), trees=[clsway.TreeSpec(preset="conifer")],
                         time=clsway.TimeSpec(frames="1-24"),
                         leaves=clsway.LeafSpec(k_petiole=k_petiole, k_tip=k_tip, d_petiole=d_petiole, d_tip=d_tip)).validate()
    s = clsway.Simulation(scene)
    speeds = [f.stats["max_speed_leaves"] for f in s.run(range(1, 25))]
    assert max(speeds) < 0.5 * clsway.Simulation.SPEED_LIMIT
    assert measure.petiole_gap(s).max() > PAPER[corner]
