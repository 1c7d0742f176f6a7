"""Tiles (clsway/tiles.py): a forest simulated tile by tile, each tile in its own process or
machine, gives the whole forest's cache bit for bit (contacts on and off, with a wind and gusts);
the partition and the halo rules; the cache's merged view and its refusals."""
import json

import numpy as np
import pytest

import clsway
from clsway.scene import ContactSpec, WindSpec, WindStageSpec
from clsway.tiles import TileSpec, halo, partition

SPACING = 4.2  # m: conifer crowns overlap their neighbours' (as in test_contacts)


def row_scene(count: int, contacts: bool) -> clsway.Scene:
    """``count`` conifers in a (slightly staggered) row, a wind along it, gusts, hard noise."""
    wind = WindSpec(points=[(-6, 5, 0), (SPACING * count, 5, 0)], coupling=0.5,
                    stages=[WindStageSpec(births=60, lifetime=4.0),
                            WindStageSpec(births=2, split_age=0.2, cone=15.0, lifetime=1.0)])
    return clsway.Scene(scene=clsway.SceneInfo(seed=4), trees=[clsway.TreeSpec(preset="conifer")],
                        forest=clsway.ForestSpec(count=count, positions=[(SPACING * i, 0.3 * (i % 2)) for i in range(count)],
                                                 random_yaw=False, scale_variation=0.0),
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0),
                        noise=clsway.NoiseSpec(amplitude=12.0, gust_amplitude=0.4), wind=[wind],
                        contacts=ContactSpec(enabled=contacts)).validate()


def _same_cache(a: clsway.Cache, b: clsway.Cache) -> None:
    for name, array in a.topology.arrays().items():
        np.testing.assert_array_equal(getattr(b.topology, name), array, err_msg=name)
    assert a.frames == b.frames
    for f in a.frames:
        x, y = a.frame(f), b.frame(f)
        for name in ("leaf_positions", "branch_positions", "voxel_positions", "wind_positions", "particle_wind_force"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=f"frame {f}: {name}")
        for key in ("contact_leaf_vertices", "wind_hit_particles", "max_speed_leaves", "step"):
            assert x.stats.get(key) == y.stats.get(key), key


@pytest.mark.parametrize("contacts", [True, False], ids=["contacts", "no-contacts"])
def test_a_forest_in_tiles_gives_the_whole_forests_cache_bit_for_bit(tmp_path, contacts):
    """Eight trees in four tiles, each tile its own simulation writing its own files into one
    cache: the merged cache equals one run's in every array (positions, voxels, wind forces,
    topology); with contacts the end tiles simulate a halo that is not the whole forest, and the
    forest does collide (the test can tell a missing neighbour)."""
    scene = row_scene(8, contacts)
    whole = clsway.simulate(scene, tmp_path / "whole", frames="1-2", voxels=True, progress=False)
    for k in range(1, 5):
        clsway.simulate(scene, tmp_path / "tiled", frames="1-2", voxels=True, progress=False, tile=TileSpec(k, 4))
    tiled = clsway.open_cache(tmp_path / "tiled")
    halos = [m["halo_trees"] for m in tiled.tile_manifests]
    assert [m["trees"] for m in tiled.tile_manifests] == [[0, 1], [2, 3], [4, 5], [6, 7]]
    assert tiled.tile_frames == {f"{k}/4": [1, 2] for k in range(1, 5)}
    _same_cache(whole, tiled)
    if contacts:
        assert whole.frame(2).stats["contact_capsule_pairs"] > 10
        assert halos == [4, 6, 6, 4]  # two rings of neighbours: the end tiles simulate 6 of the 8 trees
        # halo trees carry no leaves (none of theirs can reach the tile's frames): a tile holds its
        # own two trees' leaves only, and still gives the whole forest's bits above
        from clsway.build import Build
        per_tree = Build(scene).leaf_vertices.count // 8
        assert all(Build(scene, TileSpec(k, 4)).leaf_vertices.count == 2 * per_tree for k in (1, 2))
    else:
        assert halos == [0, 0, 0, 0]
        # each tile bins the wind in its own trees' part of the collision space (the test sees
        # the same forces from a clipped grid); the whole forest's is bigger
        from clsway.build import Build
        cells = [Build(scene, TileSpec(k, 4)).wind_plan.dims()["cells"] for k in (1, 4)] + [Build(scene).wind_plan.dims()["cells"]]
        assert max(cells[:2]) < 0.6 * cells[2], cells


def test_partition_is_balanced_compact_and_deterministic():
    rng = np.random.default_rng(1)
    xz = rng.uniform(0, 100, (203, 2))
    for n in (1, 2, 3, 7, 16):
        tiles = partition(xz, n)
        sizes = [len(t) for t in tiles]
        assert sum(sizes) == 203 and max(sizes) - min(sizes) <= 1
        assert np.array_equal(np.sort(np.concatenate(tiles)), np.arange(203))
        assert all(np.all(np.diff(t) > 0) for t in tiles)
        assert all(np.array_equal(a, b) for a, b in zip(tiles, partition(xz, n)))
    # compact: four tiles of a square are its quadrants, each about a quarter of the side wide
    for t in partition(xz, 4):
        assert np.ptp(xz[t], axis=0).max() < 60
    with pytest.raises(ValueError, match="at most one tile per tree"):
        partition(xz[:3], 4)


def test_halo_takes_two_rings_of_neighbours_within_the_gap():
    lo = np.array([[10.0 * i, 0, 0] for i in range(6)])
    hi = lo + [9.0, 10, 9]  # 1 m apart: within the gap
    assert halo(lo, hi, np.array([0])).tolist() == [1, 2]
    assert halo(lo, hi, np.array([2, 3])).tolist() == [0, 1, 4, 5]
    assert halo(lo, hi, np.array([0]), rings=1).tolist() == [1]
    far = lo * 1.5  # 6 m apart: beyond it
    assert halo(far, far + [9.0, 10, 9], np.array([0])).tolist() == []


def test_tile_specs_parse_and_refuse_bad_ones():
    assert TileSpec.parse("2/8") == TileSpec(2, 8) and TileSpec.parse(" 1 / 1 ").folder == "1-of-1"
    for bad in ("0/4", "5/4", "2", "a/b", "1/0"):
        with pytest.raises(ValueError, match="tile"):
            TileSpec.parse(bad)


def test_an_unfinished_or_mixed_tiling_is_a_clear_error(tmp_path):
    scene = row_scene(3, contacts=False)
    out = tmp_path / "c"
    clsway.simulate(scene, out, frames="1", progress=False, tile="1/3")
    clsway.simulate(scene, out, frames="1-2", progress=False, tile="3/3")
    cache = clsway.open_cache(out)
    assert cache.frames == [] and cache.tile_frames == {"1/3": [1], "2/3": [], "3/3": [1, 2]}
    with pytest.raises(clsway.CacheError, match=r"tile\(s\) 2/3 of 3 not simulated yet"):
        cache.topology
    with pytest.raises(clsway.CacheError, match="cut into 3 tiles, not 2"):
        clsway.simulate(scene, out, frames="1", progress=False, tile="1/2")
    top = json.loads((out / "manifest.json").read_text())
    assert top["tiles"] == 3 and top["trees"] == 3 and "frames" not in top


def test_a_tile_written_on_another_device_is_simulated_again_whole(tmp_path, monkeypatch):
    """Devices round differently: a tile never mixes their frames. A rerun on this device of a
    tile whose manifest names another simulates it again from the start, every frame it held
    included, and resumes from no checkpoint of the other device."""
    scene = row_scene(2, contacts=False)
    out = tmp_path / "c"
    clsway.simulate(scene, out, frames="1-2", progress=False, tile="2/2")
    path = out / "tiles" / "2-of-2" / "manifest.json"
    manifest = json.loads(path.read_text())
    here = manifest["device"]
    manifest.update(device="Another GPU", frames=[1, 2])
    path.write_text(json.dumps(manifest))
    frame_file = out / "tiles" / "2-of-2" / "frames" / "frame.0001.npz"
    stamp = frame_file.stat().st_mtime_ns
    restored = []
    monkeypatch.setattr(clsway.Simulation, "restore", lambda self, arrays: restored.append(True))
    clsway.simulate(scene, out, frames="3", progress=False, tile="2/2")
    manifest = json.loads(path.read_text())
    assert manifest["device"] == here and manifest["frames"] == [1, 2, 3] and restored == []
    assert frame_file.stat().st_mtime_ns != stamp  # frame 1 written again, on this device


def test_a_tile_too_big_for_its_device_is_refused_naming_the_tile(monkeypatch):
    from clsway.build import Build, memory_estimate
    from clsway.runtime import Runtime
    scene = row_scene(2, contacts=False)
    need = sum(memory_estimate(Build(scene, TileSpec(1, 2)).dims()).values())
    monkeypatch.setattr(Runtime, "memory_limits", lambda self: (need // 2, need))
    with pytest.raises(clsway.errors.DeviceError, match=r"tile 1/2 of this scene needs about .* more tiles"):
        clsway.Simulation(scene, tile="1/2")
