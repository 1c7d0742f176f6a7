"""Leaves: the driver (paper section 2.3, steps 1-2), the weighted mass-spring model and the
petiole tie (step 3). (Kernels against their references: tests/test_stages.py.)

Petiole gap and leaf strain are pinned at what this version measures (regressions, with 25%
headroom for other devices); the fidelity work tightens them towards its targets."""
from dataclasses import replace

import numpy as np
import pytest

import clsway
from clsway.reference.branches import drive_gain
from clsway.stages import leaves
from clsway.stages.leaves import leaf_substeps
from conftest import RUNTIMES
from sim_helpers import IDENTITY, leaf_strain, petiole_gap, small_sim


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
        leaves.drive(m, sim.params, sim.state)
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


# k_petiole, k_tip, d_petiole, d_tip -> measured over 24 frames at noise amplitude 8 (conifer, PoCL):
# petiole gap max (m), structural strain p99 max. The maxima come in the first frames (the
# start-up jolt), the same over 48 frames.
CORNERS = {(1, 0.01, 1, 0.01): (0.0115, 1.711), (1, 1, 1, 1): (0.0180, 0.139), (0.01, 0.01, 0.01, 0.01): (0.0929, 9.539),
           (0.01, 1, 0.01, 1): (0.0735, 1.297), (1, 0.01, 0.01, 1): (0.0141, 0.483), (0.01, 1, 1, 0.01): (0.0288, 0.556)}


@pytest.mark.parametrize("corner", list(CORNERS), ids=[str(c) for c in CORNERS])
def test_the_papers_whole_spring_range_is_stable_and_pinned(corner):
    """Every corner of k, D in [0.01, 1]: 1 s of strong noise, no NaN (every frame yielded), and
    the petiole gap and leaf strain no worse than measured."""
    k_petiole, k_tip, d_petiole, d_tip = corner
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(frames="1-24"),
                         leaves=clsway.LeafSpec(k_petiole=k_petiole, k_tip=k_tip, d_petiole=d_petiole, d_tip=d_tip),
                         noise=clsway.NoiseSpec(amplitude=8.0)).validate()
    s = clsway.Simulation(scene)
    gap, strain = 0.0, 0.0
    for f in s.run(range(1, 25)):
        gap = max(gap, float(petiole_gap(s).max()))
        strain = max(strain, float(np.percentile(leaf_strain(s, f.leaf_positions), 99)))
    want_gap, want_strain = CORNERS[corner]
    assert gap < 1.25 * want_gap and strain < 1.25 * want_strain, (gap, strain)
    assert gap > 0.5 * want_gap  # the measure is live: the tie holds, it does not freeze the leaves


def test_substeps_follow_the_stiffest_spring(conifer):
    soft = clsway.LeafSpec(stiffness=100.0, damping=1.0)
    stiff = clsway.LeafSpec(stiffness=20000.0)
    assert leaf_substeps(conifer, soft, 1 / 96) == 1
    assert leaf_substeps(conifer, stiff, 1 / 96) >= 4


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_petiole_tie_follows_the_twig(device):
    """Move every bone by 2 cm in one step: in improved fidelity the petiole rows follow (the
    floppy tips slosh on, underdamped as the paper's D range makes them); in the paper's, nothing
    ties them."""
    for fidelity in ("improved", "paper"):
        sim = small_sim(fidelity, device=device)
        s, B = sim.state, sim.dims["bones"]
        rest = sim.model.host("leaf_vertex_rest")
        shifted = np.tile(IDENTITY, (B, 1))
        shifted[:, 3] += 0.02
        s.write("leaf_driver", -np.ones(sim.dims["leaves"], np.int32))  # no drive: the tie alone
        params = replace(sim.params, leaf_substeps=1, dt=0.005)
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


# the paper's own model (no tie, F = 0 at R = 0): leaves leave their twigs, as it reports (gaps
# measured after 24 frames: 0.40, 0.52, 0.44 m; the tie keeps them under 0.1 m)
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
    assert petiole_gap(s).max() > PAPER[corner]
