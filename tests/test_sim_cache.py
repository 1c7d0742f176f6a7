import json
import os

import numpy as np
import pytest

import clsway
from clsway import cache as cache_mod


@pytest.fixture(scope="module")
def small_scene():
    return clsway.Scene(scene=clsway.SceneInfo(name="small", seed=2), time=clsway.TimeSpec(substeps=4, frames="1-3", preroll=0.1, settle=0.0, wind_in=0.0),
                        forest=clsway.ForestSpec(count=2, area=(20, 20), min_spacing=8),
                        trees=[clsway.TreeSpec(preset="conifer")]).validate()


@pytest.fixture(scope="module")
def sim(small_scene):
    return clsway.Simulation(small_scene)


def test_topology_is_world_space_and_consistent(sim):
    topo, forest = sim.topology, sim.build.forest
    assert topo.tree_count == 2
    assert topo.leaf_triangles.dtype == np.int32 and topo.leaf_triangles.max() < len(topo.leaf_rest_positions)
    assert topo.branch_triangles.max() < len(topo.branch_rest_positions)
    assert topo.leaf_rest_positions.dtype == np.float32
    for tree in range(2):
        m = forest.tree_transform[tree].reshape(3, 4).astype(np.float64)
        t = forest.templates[forest.tree_template[tree]]
        mine = topo.leaf_vertex_tree == tree
        want = t.leaf_vertex_rest @ m[:, :3].T + m[:, 3]
        np.testing.assert_allclose(topo.leaf_rest_positions[mine], want, atol=1e-4)
    assert np.all(np.diff(topo.leaf_vertex_leaf) >= 0) and topo.leaf_vertex_leaf.max() + 1 == sum(
        forest.templates[k].leaf_count for k in forest.tree_template)


def test_stats_report_lattice_sizes(sim):
    lat = sim.stats["templates"][0]["lattice"]
    assert lat["particles"] > 1000 and len(lat["dims"]) == 3
    assert sim.stats["voxel_particles"] == sim.dims["particles"] > 0


def test_without_noise_the_forest_stays_at_rest(small_scene):
    import dataclasses
    calm = dataclasses.replace(small_scene, noise=clsway.NoiseSpec(amplitude=0.0))
    sim = clsway.Simulation(calm)
    frames = list(sim.run([1, 2], voxels=True))
    assert [f.index for f in frames] == [1, 2]
    for f in frames:
        # Lattice and leaf springs measure rest on the same float32 rest pose (exact equilibrium);
        # bones rebuild their SSD transforms from float32 directions every step, identity only to
        # rounding (1e-7 of ~10 m coordinates, bounded by the return spring), and the petiole ties
        # follow them: tens of micrometres at most.
        np.testing.assert_allclose(f.leaf_positions, sim.topology.leaf_rest_positions, atol=5e-5)
        np.testing.assert_allclose(f.branch_positions, sim.topology.branch_rest_positions, atol=2e-5)
        np.testing.assert_array_equal(f.voxel_positions, sim.model.host("particle_rest"))
        assert f.voxel_positions.shape == (sim.dims["particles"], 3)


def test_noise_moves_the_forest_and_voxels_on_request(sim):
    frame = list(sim.run([1, 2], voxels=True))[-1]
    moved = np.linalg.norm(frame.leaf_positions - sim.topology.leaf_rest_positions, axis=1)
    assert 1e-4 < np.sqrt((moved ** 2).mean()) < 0.2
    assert frame.voxel_positions.shape == (sim.dims["particles"], 3)
    assert frame.stats["max_speed_leaves"] < 10


def test_cache_round_trip(small_scene, tmp_path):
    out = tmp_path / "cache"
    cache = clsway.simulate(small_scene, out, frames="1-3", progress=False)
    assert cache.frames == [1, 2, 3]
    assert sorted(p.name for p in (out / "tiles" / "1-of-1" / "frames").iterdir()) == ["frame.0001.npz", "frame.0002.npz", "frame.0003.npz"]
    reopened = clsway.open_cache(out)
    sim_topo = clsway.Simulation(small_scene).topology
    for name, array in sim_topo.arrays().items():
        np.testing.assert_array_equal(getattr(reopened.topology, name), array, err_msg=name)
    f = reopened.frame(2)
    assert f.index == 2 and f.leaf_positions.dtype == np.float32
    # Same scene, same device: a fresh run gives the cached frame, to the encoding's half quantum.
    fresh = list(clsway.Simulation(small_scene).run([1, 2]))[-1]
    for name, rest in (("leaf_positions", sim_topo.leaf_rest_positions), ("branch_positions", sim_topo.branch_rest_positions)):
        exact = getattr(fresh, name)
        bound = np.abs(exact.astype(np.float64) - rest).max() / 32767 / 2 + 1e-5
        assert np.abs(getattr(f, name).astype(np.float64) - exact).max() <= bound, name
    assert f.stats["step"] == round(small_scene.time.preroll / small_scene.dt) + 8
    with pytest.raises(clsway.CacheError, match="frame 9 is not in this cache"):
        reopened.frame(9)
    # Frame 3 is frame 3 whatever range a farm machine is given.
    alone = next(clsway.Simulation(small_scene).run([3]))
    again = clsway.cache.encode_positions(alone.leaf_positions, sim_topo.leaf_rest_positions,
                                          clsway.cache.tree_starts(sim_topo.leaf_vertex_tree, sim_topo.tree_index))
    np.testing.assert_array_equal(again[0], np.load(out / "tiles" / "1-of-1" / "frames" / "frame.0003.npz")["leaf_offset"])
    # Static topology is written once: a second run over more frames does not rewrite it.
    stamp = (out / "tiles" / "1-of-1" / "topology.npz").stat().st_mtime_ns
    clsway.simulate(small_scene, out, frames="4", progress=False)
    assert (out / "tiles" / "1-of-1" / "topology.npz").stat().st_mtime_ns == stamp
    assert clsway.open_cache(out).frames == [1, 2, 3, 4]


def test_cache_of_another_scene_is_refused(small_scene, tmp_path):
    out = tmp_path / "cache"
    clsway.simulate(small_scene, out, frames="1", progress=False)
    other = clsway.Scene(forest=clsway.ForestSpec(count=1)).validate()
    with pytest.raises(clsway.CacheError, match="written for scene hash"):
        clsway.simulate(other, out, frames="1", progress=False)
    with pytest.raises(clsway.CacheError, match="not a clsway cache"):
        clsway.open_cache(tmp_path)


def test_atomic_write_leaves_old_file_intact_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "f.bin"
    cache_mod.atomic_write_bytes(target, b"old")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        cache_mod.atomic_write_bytes(target, b"new" * 1000)
    monkeypatch.undo()
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]  # no temporary left behind


def test_manifest_is_valid_json_after_every_frame(small_scene, tmp_path):
    out = tmp_path / "c"
    clsway.simulate(small_scene, out, frames="1-2", progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "clsway-cache" and manifest["tiles"] == 1
    assert manifest["scene_hash"] == small_scene.hash()
    assert json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())["frames"] == [1, 2]


def test_position_encoding_error_and_size():
    from clsway.cache import decode_positions, encode_positions
    rng = np.random.default_rng(0)
    rest = rng.uniform(-60, 60, (10000, 3)).astype(np.float32)
    moved = (rest + rng.normal(0, 0.3, rest.shape)).astype(np.float32)
    q, quantum = encode_positions(moved, rest)
    assert q.dtype == np.int16 and q.nbytes == moved.nbytes // 2
    back = decode_positions(q, quantum, rest)
    err = np.abs(back.astype(np.float64) - moved).max()
    assert quantum.shape == (1,) and err <= float(quantum[0]) / 2 + 8e-6 and err < 5e-5  # metres: well under a tenth of a millimetre
    still = decode_positions(*encode_positions(rest, rest), rest)
    np.testing.assert_array_equal(still, rest)  # at rest: exact


def test_the_branches_are_skinned_once_a_frame_and_read_the_same(monkeypatch):
    """A run skins the branch vertices when a frame (or a checkpoint) reads them, not every step:
    a frame's vertices are what skinning every step gives, to the bit, and the skinning launches
    once a frame."""
    from clsway.stages import branches
    scene = clsway.Scene(forest=clsway.ForestSpec(count=1)).validate()
    lazy, eager = clsway.Simulation(scene), clsway.Simulation(scene)
    skin, skinned = branches.skin, []

    def counted(model, params, state):
        skinned.append(model is lazy.model)
        skin(model, params, state)
    monkeypatch.setattr(branches, "skin", counted)
    eager_step = eager.step

    def step_and_skin():
        eager_step()
        counted(eager.model, eager.params, eager.state)
    eager.step = step_and_skin
    for a, b in zip(lazy.run(range(1, 4)), eager.run(range(1, 4))):
        np.testing.assert_array_equal(a.branch_positions, b.branch_positions)
    assert skinned.count(True) <= 3 + 1 < 3 * scene.time.substeps < skinned.count(False)  # the frames' and the start's
    np.testing.assert_array_equal(lazy.checkpoint()["branch_vertex_pos"], eager.checkpoint()["branch_vertex_pos"])
