"""The wind inside a whole simulation: large sway where the path runs, nothing changed where the
coupling is off, and what frames and caches hand out."""
import numpy as np
import pytest

import clsway
from clsway.scene import WindSpec, WindStageSpec

STAGES = [WindStageSpec(births=120, cone=3.0, lifetime=6.0), WindStageSpec(births=2, split_age=0.5, cone=12.0, lifetime=2.0)]


def two_conifers(coupling=0.05, wind=True, preroll=0.5):
    """One conifer on the path (x axis, 6 m up), one 14 m beside it."""
    winds = [WindSpec(points=[(-25, 6, 0), (25, 6, 0)], kind="linear", coupling=coupling, stages=STAGES)] if wind else []
    return clsway.Scene(scene=clsway.SceneInfo(seed=2), time=clsway.TimeSpec(preroll=preroll, settle=0.0, wind_in=0.0),
                        trees=[clsway.TreeSpec(preset="conifer")],
                        forest=clsway.ForestSpec(count=2, positions=[(0, 0), (0, 14)], random_yaw=False),
                        wind=winds).validate()


@pytest.fixture(scope="module")
def windy_run():
    sim = clsway.Simulation(two_conifers())
    rest = sim.topology.leaf_rest_positions
    tree = sim.topology.leaf_vertex_tree
    square, frames = np.zeros(2), []
    for frame in sim.run(range(1, 25)):
        square += np.bincount(tree, ((frame.leaf_positions - rest) ** 2).sum(1)) / np.bincount(tree)
        frames.append(frame)
    return sim, np.sqrt(square / 24), frames


def test_the_crossed_tree_sways_far_more(windy_run):
    sim, rms, frames = windy_run
    on_path, beside = rms
    assert on_path > 8 * beside, rms
    assert beside > 0.003  # the other tree keeps its small sway (mm to cm)
    last = frames[-1].stats
    assert last["max_speed_lattice"] < 5.0 and last["wind_dropped"] == 0


def test_frames_hand_out_the_wind(windy_run, tmp_path):
    sim, _, frames = windy_run
    f = frames[-1]
    assert f.wind_positions.dtype == np.float32 and f.wind_positions.shape[1] == 3
    assert f.wind_stage.dtype == np.int32 and set(np.unique(f.wind_stage)) == {1, 2}
    assert f.wind_speed.dtype == np.float32 and len(f.wind_speed) == len(f.wind_positions)
    stage1 = f.wind_speed[f.wind_stage == 1]
    assert stage1.min() >= 6.0 - 1e-4 and stage1.max() <= 7.0 + 1e-4  # speed 6 + U(0, 1), no decay
    force = f.particle_wind_force
    assert force.shape == (sim.dims["particles"],) and force.dtype == np.float32
    tree = sim.model.host("particle_tree")
    assert force[tree == 0].max() > 1.0 and force[tree == 1].max() == 0.0  # 14 m away: no hit
    assert f.stats["wind_hit_particles"] == np.count_nonzero(force)
    # through the cache, unchanged
    writer = clsway.cache.CacheWriter(tmp_path, "h", "t")
    writer.write_topology(sim.topology)
    writer.write_frame(f)
    back = clsway.open_cache(tmp_path).frame(f.index)
    np.testing.assert_array_equal(back.particle_wind_force, f.particle_wind_force)  # exact (sparse)
    np.testing.assert_array_equal(back.wind_stage, f.wind_stage)
    assert back.wind_positions.dtype == np.float32  # stored as half floats: for drawing
    np.testing.assert_allclose(back.wind_positions, f.wind_positions, atol=0.02)
    np.testing.assert_allclose(back.wind_speed, f.wind_speed, rtol=1e-3)
    top = clsway.open_cache(tmp_path).topology
    assert top.leaf_vertex_particle.max() < sim.dims["particles"]


def test_coupling_zero_equals_no_wind_bit_for_bit():
    runs = []
    for scene in (two_conifers(coupling=0.0, preroll=0.1), two_conifers(wind=False, preroll=0.1)):
        sim = clsway.Simulation(scene)
        runs.append([(f.leaf_positions.copy(), f.branch_positions.copy()) for f in sim.run([1, 2])])
    for (leaf_a, branch_a), (leaf_b, branch_b) in zip(*runs):
        assert np.array_equal(leaf_a, leaf_b) and np.array_equal(branch_a, branch_b)
