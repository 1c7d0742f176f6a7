"""The paper's motion claims, measured on a whole tree: after the wind stops the tree swings back
past rest and settles, its oscillation decaying (揺れ戻し, §3.2); in both fidelities."""
import numpy as np
import pytest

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


@pytest.mark.parametrize("fidelity", ["improved", "paper"])
def test_a_tree_swings_back_when_the_wind_stops(fidelity):
    """A conifer leans in a strong wind (no noise, so the motion is the wind's alone); the wind is
    cut: the crown swings back past rest and oscillates about it, each swing smaller. Improved:
    the tether sets a period of about 2 s and after 4 s less than a fifth of the lean is left.
    Paper: no tether, only the inter-particle force brings the box back (the lattice's own
    bending, pinned at its base): it swings back too, more slowly, and decays by its damping."""
    scene = small_scene(fidelity, wind=True)
    scene.noise.amplitude = 0.0
    scene.wind[0].coupling = 2.0
    sim = clsway.Simulation(scene)
    off = 2 * 96
    lean = _lean(sim, off, off + (4 if fidelity == "improved" else 8) * 96)
    before, after = lean[off - 1], lean[off:]
    assert before > 0.01, before  # the crown leaned downwind
    crossings = np.flatnonzero(np.diff(np.sign(after)) != 0)
    assert len(crossings) >= 3, f"no swing-back oscillation ({len(crossings)} crossings)"
    peaks = [np.abs(after[a:b]).max() for a, b in zip(crossings[:-1], crossings[1:])]
    assert all(p1 < p0 for p0, p1 in zip(peaks, peaks[1:])), peaks  # each swing smaller
    if fidelity == "improved":
        assert np.abs(after[-96:]).max() < 0.2 * before
