"""The paper's motion claims, measured on a whole tree: after the wind stops the tree swings back
past rest and settles, its oscillation decaying (揺れ戻し, §3.2). And what paper mode shows."""
import numpy as np

import clsway
from sim_helpers import small_scene


def _lean(sim, wind_off_step: int, steps: int):
    """Mean x displacement (m, the wind's direction) of the lattice's top fifth, every step; the
    wind's force is cut (coupling 0) at ``wind_off_step``."""
    rest = sim.model.host("particle_rest")
    top = rest[:, 1] > rest[:, 1].min() + 0.8 * np.ptp(rest[:, 1])
    out = []
    for k in range(steps):
        if k == wind_off_step:
            sim.model.write("path_coupling", np.zeros(sim.dims["paths"], np.float32))
        sim.step()
        out.append(float((sim.state.host("particle_pos")[top, 0] - rest[top, 0]).mean()))
    return np.array(out)


def _windy_conifer(fidelity, coupling, voxel_size=None):
    scene = small_scene(fidelity, wind=True)
    scene.noise.amplitude = 0.0  # the motion is the wind's alone
    scene.wind[0].coupling = coupling
    scene.wind[0].gust = 0.0  # a steady wind, then none: the swing-back alone (gusts: tests/test_gusts.py)
    scene.lattice.voxel_size = voxel_size
    sim = clsway.Simulation(scene.validate())
    # The leaves never act back on the lattice: carried on their twigs (as a coarse level of
    # detail's are) the lean is the same to the bit, without a strong wind's leaf-limiter passes.
    sim.model.write("tree_leaves_carried", np.ones(sim.dims["trees"], np.uint8))
    return sim


def test_a_tree_swings_back_when_the_wind_stops():
    """Improved fidelity: a conifer sways in a strong wind; the wind is cut at 2 s: the crown
    swings back past rest and oscillates about it (the tether sets a period of about 2 s), each
    swing smaller; after 4 s less than half of the first swing is left. (Measured: swings of 6.6,
    5.6 and 2.5 cm on the leaf-sized box.)"""
    sim = _windy_conifer("improved", 2.0, voxel_size=0.3)  # a coarse box (10x fewer particles): quicker
    second = round(1 / sim.scene.dt)  # steps
    off = 2 * second
    after = _lean(sim, off, off + 4 * second)[off:]
    crossings = np.flatnonzero(np.diff(np.sign(after)) != 0)
    assert len(crossings) >= 3, f"no swing-back oscillation ({len(crossings)} crossings)"
    peaks = [np.abs(after[a:b]).max() for a, b in zip(crossings[:-1], crossings[1:])]
    assert peaks[0] > 0.02 and all(p1 < p0 for p0, p1 in zip(peaks, peaks[1:])), peaks
    assert np.abs(after[-second:]).max() < 0.5 * peaks[0]  # the last second


def test_paper_mode_has_no_tether_and_its_crown_drifts():
    """Paper fidelity, the same wind (a quarter of the coupling): with no tether a tree's sparse box
    has no stiffness to come back with: held only by its pinned base through the trunk's few
    voxels, the crown drifts on after the wind stops (measured: 39 cm 8 s later, still moving).
    The swing-back the paper shows needs its stiff dense box: tests/test_lattice_physics.py shows
    it on a dense column under Pf_m alone (and a coarse box, 0.3 m voxels, does not drift)."""
    sim = _windy_conifer("paper", 0.5)
    second = round(1 / sim.scene.dt)  # steps
    off = 2 * second
    after = _lean(sim, off, off + 6 * second)[off:]
    assert abs(after[-1]) > 0.1 and abs(after[-1]) > abs(after[-second // 2])  # far from rest, and still going
