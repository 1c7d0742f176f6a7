"""Small sway end to end on the default broadleaf: the invariants of docs/method.md (small sway, leaves and bone tips)."""
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway import measure
from conftest import RUNTIMES


@pytest.fixture(scope="module", params=[(r, f) for r in RUNTIMES for f in ("improved", "paper")],
                ids=[f"{r.description}-{f}" for r in RUNTIMES for f in ("improved", "paper")])
def run(request):
    device, fidelity = request.param
    scene = clsway.load_scene(Path(__file__).resolve().parent.parent / "scenes" / "single_tree.toml")
    scene.scene.fidelity = fidelity
    scene.time.preroll = 0.5
    sim = clsway.Simulation(scene, device=device)
    frames, gaps = [], []
    for f in sim.run(range(1, 49), voxels=True):
        frames.append(f)
        gaps.append(float(measure.petiole_gap(sim).max()))
    return fidelity, sim, frames, np.array(gaps)


def test_leaves_stay_on_their_twigs_and_keep_their_shape(run):
    """single_tree.toml, 48 frames after 0.5 s of preroll. Improved: in every frame triangle edge
    strain p99 at most 5% and max at most 20%, petiole gap at most 2 mm (measured before the
    limiter: p99 0.53 at frame 1, gap 8.1 mm). Paper: no tie, no limiter: leaves drift off their
    twigs (73 cm by frame 48) and stretch (p99 0.55)."""
    fidelity, sim, frames, gaps = run
    edges = measure.triangle_edges(sim.topology)
    strain = [measure.edge_strain(sim.topology, f.leaf_positions, edges) for f in frames]
    p99, worst = np.array([np.percentile(x, 99) for x in strain]), np.array([x.max() for x in strain])
    if fidelity == "improved":
        assert p99.max() <= 0.05 and worst.max() <= 0.2 and gaps.max() <= 0.002, (p99.max(), worst.max(), gaps.max())
    else:
        assert gaps[-1] > 0.3 and p99.max() > 0.2, (gaps[-1], p99.max())
    d = np.linalg.norm(frames[-1].leaf_positions - sim.topology.leaf_rest_positions, axis=1)
    assert np.sqrt((d ** 2).mean()) > 5e-4  # it sways


def test_inner_crown_is_calmer_than_outer(run):
    """Paper §3.2: Pf_m keeps inner particles near rest, in both fidelities (the lattice is the
    paper's), and so inner leaves where they stay on their twigs (improved: paper leaves drift
    off, so their calm says nothing of the lattice's)."""
    fidelity, sim, frames, _ = run
    if fidelity == "improved":
        t = sim.build.forest.templates[sim.build.forest.tree_template[0]]
        rest = sim.topology.leaf_rest_positions.astype(np.float64)
        leaf = sim.topology.leaf_vertex_leaf
        centroid = np.array([rest[leaf == i].mean(0) for i in range(t.leaf_count)])
        radial = np.linalg.norm(centroid - centroid.mean(0), axis=1)
        inner = (radial <= np.median(radial))[leaf]
        sq = sum(np.sum((f.leaf_positions - rest) ** 2, axis=1) for f in frames[8:])
        assert np.sqrt(sq[inner].mean()) < 0.97 * np.sqrt(sq[~inner].mean())
    # The lattice itself: particles with all 26 neighbours move less than those on its surface.
    prest = sim.model.host("particle_rest")
    lat = sim.build.lattices[sim.build.forest.tree_template[0]]
    full = (lat.particle_neighbors >= 0).all(1) & (lat.particle_pinned == 0)
    surface = ~(lat.particle_neighbors >= 0).all(1) & (lat.particle_pinned == 0)
    psq = sum(np.sum((f.voxel_positions - prest) ** 2, axis=1) for f in frames[8:])
    assert np.sqrt(psq[full].mean()) < 0.8 * np.sqrt(psq[surface].mean())


def test_bones_keep_length_in_improved_and_stretch_in_paper(run):
    fidelity, sim, _, _ = run
    tip, head = sim.state.host("tip_pos"), sim.state.host("bone_head")
    h0, t0 = sim.model.host("bone_rest_head"), sim.model.host("bone_rest_tail")
    change = np.abs(np.linalg.norm(tip - head, axis=1) / np.linalg.norm(t0 - h0, axis=1) - 1)
    if fidelity == "improved":
        assert change.max() < 1e-4
    else:
        assert change.max() > 1e-2


def test_bit_identical_across_runs_and_work_group_sizes(monkeypatch):
    """No work-item reads what another writes in the same launch: same scene, same bits, whatever
    the local size (gusts and wind on, so every stage runs; the wind's bins fill in atomics'
    order, which the fixed-point gather makes irrelevant)."""
    wind = clsway.WindSpec(points=[(-10, 5, 0), (10, 5, 0)],
                           stages=[clsway.WindStageSpec(births=80, lifetime=3.0), clsway.WindStageSpec(births=2, split_age=0.2, lifetime=1.0)])
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0),
                         noise=clsway.NoiseSpec(gust_amplitude=2.0), wind=[wind]).validate()

    def frames():
        sim = clsway.Simulation(scene, device=RUNTIMES[0])
        out = [(f.leaf_positions.copy(), f.branch_positions.copy(), f.particle_wind_force.copy()) for f in sim.run([1, 2, 3])]
        assert out[-1][2].any()  # the wind reaches the tree
        return out

    a, b = frames(), frames()
    from clsway.runtime import Runtime
    enqueue = Runtime.enqueue
    monkeypatch.setattr(Runtime, "enqueue", lambda self, k, n, *args, local_size=64, items=None: enqueue(self, k, n, *args, local_size=1 if local_size == 1 else 16, items=items))
    c = frames()
    for run_a, run_b, run_c in zip(a, b, c):  # leaves, branches, |F_big|
        for x, y, z in zip(run_a, run_b, run_c):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
    assert not np.array_equal(a[0][0], a[2][0])  # and it moves
