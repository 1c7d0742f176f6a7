"""Small sway end to end on the default broadleaf: the invariants of SPEC §4-5."""
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway.trees.template import SPRING_STRUCTURAL


@pytest.fixture(scope="module", params=["improved", "paper"])
def run(request):
    scene = clsway.load_scene(Path(__file__).resolve().parent.parent / "scenes" / "single_tree.toml")
    scene.scene.fidelity = request.param
    scene.time.preroll = 0.5
    sim = clsway.Simulation(scene)
    frames = list(sim.run(range(1, 49), voxels=True))
    return request.param, sim, frames


def test_stable_and_moving(run):
    fidelity, sim, frames = run
    rest = sim.topology.leaf_rest_positions
    # The paper's F = a/R is unbounded as R -> 0 and tears leaves off (its own report): fast, but
    # within the watchdog's limit; the improved fidelity's clamp keeps leaves slow.
    # (every frame was yielded, so the watchdog saw no NaN and nothing over SPEED_LIMIT; these
    # bounds are tighter: measured maxima are 0.65 m/s improved and 6.8 m/s paper)
    limit = 5.0 if fidelity == "improved" else 0.5 * clsway.Simulation.SPEED_LIMIT
    for f in frames:
        assert f.stats["max_speed_leaves"] < limit
    d = np.linalg.norm(frames[-1].leaf_positions - rest, axis=1)
    assert np.sqrt((d ** 2).mean()) > 5e-4  # it sways


@pytest.mark.parametrize("run", ["improved"], indirect=True)  # paper leaves drift off: no calm to measure
def test_inner_crown_is_calmer_than_outer(run):
    """Paper §3.2: Pf_m keeps inner particles, and so inner leaves, near rest."""
    fidelity, sim, frames = run
    t = sim.forest.templates[sim.forest.tree_template[0]]
    rest = sim.topology.leaf_rest_positions.astype(np.float64)
    leaf = sim.topology.leaf_vertex_leaf
    centroid = np.array([rest[leaf == i].mean(0) for i in range(t.leaf_count)])
    radial = np.linalg.norm(centroid - centroid.mean(0), axis=1)
    inner = (radial <= np.median(radial))[leaf]
    sq = sum(np.sum((f.leaf_positions - rest) ** 2, axis=1) for f in frames[8:])
    assert np.sqrt(sq[inner].mean()) < 0.97 * np.sqrt(sq[~inner].mean())
    # The lattice itself: particles with all 26 neighbours move less than those on its surface.
    prest = sim.rt.to_host(sim.particle_rest, (sim.particle_count, 3), np.float32)
    lat = sim.lattices[sim.forest.tree_template[0]]
    full = (lat.particle_neighbors >= 0).all(1) & (lat.particle_pinned == 0)
    surface = ~(lat.particle_neighbors >= 0).all(1) & (lat.particle_pinned == 0)
    psq = sum(np.sum((f.voxel_positions - prest) ** 2, axis=1) for f in frames[8:])
    assert np.sqrt(psq[full].mean()) < 0.8 * np.sqrt(psq[surface].mean())


def test_bones_keep_length_in_improved_and_stretch_in_paper(run):
    fidelity, sim, _ = run
    B = sim.bones.count
    tip = sim.rt.to_host(sim.tip_pos, (B, 3), np.float32)
    head = sim.rt.to_host(sim.bone_head, (B, 3), np.float32)
    h0 = sim.rt.to_host(sim.bone_rest_head, (B, 3), np.float32)
    t0 = sim.rt.to_host(sim.bone_rest_tail, (B, 3), np.float32)
    change = np.abs(np.linalg.norm(tip - head, axis=1) / np.linalg.norm(t0 - h0, axis=1) - 1)
    if fidelity == "improved":
        assert change.max() < 1e-4
    else:
        assert change.max() > 1e-2


def test_leaves_keep_their_shape_in_improved(run):
    fidelity, sim, frames = run
    t = sim.forest.templates[sim.forest.tree_template[0]]
    pairs = t.spring_pair[t.spring_kind == SPRING_STRUCTURAL]
    rest = sim.topology.leaf_rest_positions.astype(np.float64)
    L0 = np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1)
    p = frames[-1].leaf_positions.astype(np.float64)
    strain = np.abs(np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) / L0 - 1)
    # Measured at frame 48 on PoCL: p50 0.003 / 0.002, p99 0.145 (improved).
    assert np.percentile(strain, 50) < 0.02
    if fidelity == "improved":
        assert np.percentile(strain, 99) < 0.25


def test_bit_identical_across_runs_and_work_group_sizes(monkeypatch):
    """No work-item reads what another writes in the same launch: same scene, same bits, whatever
    the local size (gusts and wind on, so every stage runs; the wind's bins fill in atomics'
    order, which the fixed-point gather makes irrelevant)."""
    wind = clsway.WindSpec(points=[(-10, 5, 0), (10, 5, 0)],
                           stages=[clsway.WindStageSpec(births=80, lifetime=3.0), clsway.WindStageSpec(births=2, split_age=0.2, lifetime=1.0)])
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(preroll=0.0),
                         noise=clsway.NoiseSpec(gust_amplitude=2.0), wind=[wind]).validate()

    def frames():
        sim = clsway.Simulation(scene)
        out = [(f.leaf_positions.copy(), f.branch_positions.copy(), f.particle_wind_force.copy()) for f in sim.run([1, 2, 3])]
        assert out[-1][2].any()  # the wind reaches the tree
        return out

    a, b = frames(), frames()
    from clsway.runtime import Runtime
    launch = Runtime.launch
    monkeypatch.setattr(Runtime, "launch", lambda self, k, n, *args, local_size=64: launch(self, k, n, *args, local_size=1 if local_size == 1 else 16))
    c = frames()
    for run_a, run_b, run_c in zip(a, b, c):  # leaves, branches, |F_big|
        for x, y, z in zip(run_a, run_b, run_c):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
    assert not np.array_equal(a[0][0], a[2][0])  # and it moves
