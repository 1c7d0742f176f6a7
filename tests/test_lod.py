"""Level of detail (clsway.lod): the level each tree gets from the camera, what a coarser level
keeps (topology, noise keys, the wind's hit radius), its kernels against the reference, and the
leaves of a coarse tree riding on their twigs."""
from dataclasses import replace

import numpy as np
import pytest

import clsway
from clsway.forest import build_forest
from clsway.lattice import build_lattice
from clsway import lod
from clsway.lod import frame_levels, tree_levels
from clsway.camera import CameraPose
from clsway.scene import CameraKey, CameraSpec, LodSpec
from clsway.stages import branches, lattice, leaves
from conftest import RUNTIMES
from sim_helpers import assert_fields_close, assert_mostly_close, on_both, perturb


def test_level_follows_the_voxel_edge_on_screen():
    """A 1 m box straight ahead at depth d, edge h = 0.1 m, 1000 px wide with a 90 degree field
    of view (focal 500 px): the edge spans 50 / d px at its nearest corner, d - 0.5."""
    pose = CameraPose(np.zeros(3), np.array([0.0, 0.0, -1.0]), 90.0)
    depths = np.array([10.5, 30.5, 60.5, 120.5, 250.5])   # nearest corner at 10, 30, 60, 120, 250 m
    lo = np.stack([np.full(5, -0.5), np.full(5, -0.5), -depths - 0.5], 1)
    hi = lo + 1.0
    h = np.full(5, 0.1)
    got = frame_levels(pose, 1000, 500, lo, hi, h, pixels=1.0, max_level=3)
    # 5, 1.67, 0.83, 0.42, 0.2 px: level L needs 2^L x size < 1
    want = [0, 0, 0, 1, 2]
    assert got.tolist() == want
    assert frame_levels(pose, 1000, 500, lo, hi, h, pixels=1.0, max_level=1).tolist() == [0, 0, 0, 1, 1]
    # outside the view (behind, or off to the side): the coarsest level
    side = np.array([[200.0, -0.5, -10.0]]), np.array([[201.0, 0.5, -9.0]])
    behind = np.array([[-0.5, -0.5, 5.0]]), np.array([[0.5, 0.5, 6.0]])
    for box in (side, behind):
        assert frame_levels(pose, 1000, 500, *box, np.array([0.1]), 1.0, 2).tolist() == [2]
    # a box around the camera is seen at full resolution
    assert frame_levels(pose, 1000, 500, np.array([[-1.0, -1, -1]]), np.array([[1.0, 1, 1]]), np.array([0.1]), 1.0, 2)[0] == 0


def _two_conifers(lod=True, max_level=2, camera_x=0.0, frames="1-4"):
    """A conifer in front of the camera and one 60 m to its side, out of the view."""
    return clsway.Scene(scene=clsway.SceneInfo(seed=4), trees=[clsway.TreeSpec(preset="conifer")],
                        forest=clsway.ForestSpec(count=2, positions=[(0, 0), (60, 0)]),
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0, frames=frames),
                        camera=CameraSpec(keys=[CameraKey(frame=1, position=(camera_x, 8, 30), target=(camera_x, 6, 0), fov=40)]),
                        lod=LodSpec(enabled=lod, max_level=max_level)).validate()


def test_the_shot_takes_the_finest_level_any_frame_needs():
    """A camera dollying from the near tree to beside the far one: the far tree is seen close in
    the last frames, so it stays at full resolution for the whole shot; without the dolly it is
    outside the view and takes the coarsest level."""
    scene = _two_conifers()
    lo, hi = np.array([[-3.0, 0, -3], [297, 0, -3]]), np.array([[3.0, 14, 3], [303, 14, 3]])
    h = np.full(2, 0.14)
    assert tree_levels(scene, lo, hi, h).tolist() == [0, 2]
    dolly = replace(scene, camera=CameraSpec(keys=[CameraKey(frame=1, position=(0, 8, 30), target=(0, 6, 0)),
                                                   CameraKey(frame=4, position=(300, 8, 30), target=(300, 6, 0))]))
    assert tree_levels(dolly, lo, hi, h).tolist() == [0, 0]
    assert tree_levels(replace(scene, lod=LodSpec(enabled=False)), lo, hi, h).tolist() == [0, 0]


def test_camera_keys_join_the_hash_only_with_lod():
    on, off = _two_conifers(lod=True), _two_conifers(lod=False)
    for scene in (on, off):
        moved = replace(scene, camera=CameraSpec(keys=[CameraKey(frame=1, position=(5, 8, 30), target=(0, 6, 0))]))
        resized = replace(scene, render=replace(scene.render, resolution=(1920, 1080)))
        changed = {moved.hash() != scene.hash(), resized.hash() != scene.hash()}
        assert changed == ({True} if scene.lod.enabled else {False})
        assert moved.hash(render=True) != scene.hash(render=True)
    # off, the section's own keys leave the hash alone (caches from before it existed stay valid)
    assert replace(off, lod=LodSpec(enabled=False, pixels=3.0)).hash() == off.hash()
    assert replace(on, lod=LodSpec(enabled=True, pixels=3.0)).hash() != on.hash()


@pytest.fixture(scope="module", params=RUNTIMES, ids=[r.description for r in RUNTIMES])
def lod_sim(request):
    sim = clsway.Simulation(_two_conifers(), device=request.param)
    for _ in range(5):
        sim.step()
    return sim


def test_a_coarse_tree_keeps_its_topology_and_the_full_resolution_noise_keys(lod_sim):
    full = clsway.Simulation(_two_conifers(lod=False), device="numpy")
    b, f = lod_sim.build, full.build
    assert b.tree_level.tolist() == [0, 2] and f.tree_level.tolist() == [0, 0]
    for name in ("leaf_triangles", "branch_triangles", "leaf_vertex_tree", "leaf_vertex_leaf", "leaf_vertex_petiole"):
        np.testing.assert_array_equal(getattr(lod_sim.topology, name), getattr(full.topology, name), err_msg=name)
    np.testing.assert_array_equal(lod_sim.topology.leaf_rest_positions, full.topology.leaf_rest_positions)
    for dim in ("leaves", "leaf_vertices", "bones", "branch_vertices"):
        assert lod_sim.dims[dim] == full.dims[dim]
    p0, p1 = b.particles.tree_start[1:3] - b.particles.tree_start[1]
    fine_count = f.particles.tree_start[2] - f.particles.tree_start[1]
    assert 0 < p1 - p0 < fine_count / 10
    # each coarse corner is a full-resolution corner: same rest position, same noise key
    rest, key = lod_sim.model.host("particle_rest"), lod_sim.model.host("particle_key")
    frest, fkey = full.model.host("particle_rest"), full.model.host("particle_key")
    coarse = slice(b.particles.tree_start[1], b.particles.tree_start[2])
    fine = slice(f.particles.tree_start[1], f.particles.tree_start[2])
    lookup = {k: p for k, p in zip(fkey[fine].tolist(), frest[fine])}
    matched = [k in lookup for k in key[coarse].tolist()]
    assert np.mean(matched) > 0.2  # the rest lie where the full-resolution lattice is empty
    for k, p in zip(key[coarse][matched], rest[coarse][matched]):
        np.testing.assert_allclose(p, lookup[int(k)], atol=1e-5)
    # the wind hits a coarse particle as it hits a full-resolution one
    np.testing.assert_array_equal(lod_sim.model.host("tree_particle_radius"), 0.5 * f.tree_h_full)
    assert lod_sim.model.host("tree_h")[1] == pytest.approx(4 * f.tree_h_full[1], rel=1e-6)


def _decode(key):
    key = key.astype(np.int64)
    return np.stack([(key >> 21) - 1024, key & 1023, ((key >> 10) & 2047) - 1024], 1)


@pytest.mark.parametrize("level", [1, 2])
def test_coarse_lattice_corners_are_full_resolution_corners(level):
    """Every coarse particle's key names the full-resolution corner at its rest position (dense
    box index from the geometry's lowest corner), and the full lattice's particle there, where
    it has one, has that key too."""
    template = build_forest(_two_conifers(lod=False)).templates[0]
    fine = build_lattice(template)
    coarse = build_lattice(template, fine.h * 2 ** level, level=level)
    assert coarse.h == pytest.approx(2 ** level * fine.h)
    geometry_lo = fine.origin + fine.h * np.array([1, 0, 1])  # one shell voxel in x and z
    at = geometry_lo + _decode(coarse.particle_key) * fine.h
    np.testing.assert_allclose(at, coarse.particle_rest, atol=2e-5)
    assert len(set(coarse.particle_key.tolist())) == coarse.particle_count
    fine_at = {k: p for k, p in zip(fine.particle_key.tolist(), fine.particle_rest)}
    shared = [k for k in coarse.particle_key.tolist() if k in fine_at]
    assert len(shared) > coarse.particle_count // 5
    rest = dict(zip(coarse.particle_key.tolist(), coarse.particle_rest))
    for k in shared:
        np.testing.assert_allclose(rest[k], fine_at[k], atol=2e-5)


def test_stages_with_a_coarse_tree_match_the_reference(lod_sim):
    """The lattice at two voxel edges, the branches' drive, and the leaves (driven on the fine
    tree, carried on the coarse one) against NumPy, from the same state (tolerances as in
    test_stages.py)."""
    sim = lod_sim
    perturb(sim.state, {"particle_pos": 0.02, "particle_vel": 0.3, "noise_value": 1.0}, seed=2)
    device, reference = on_both(sim, lattice.integrate)
    assert_fields_close(device, reference, {"particle_pos": 1e-5, "particle_vel": 2e-3, "particle_accel": 2e-2})
    device, reference = on_both(sim, branches.drive)
    assert_fields_close(device, reference, {"tip_vel": 1e-4, "tip_target": 1e-5, "tip_home": 1e-5})
    device, reference = on_both(sim, leaves.drive, 0)
    assert_fields_close(device, reference, {"leaf_driver": 0, "leaf_drive": (1e-4, 1e-6)})
    carried = slice(sim.build.leaves.tree_start[1], sim.build.leaves.tree_start[2])
    assert np.all(device.host("leaf_driver")[carried] == -1)
    assert np.any(device.host("leaf_driver")[: sim.build.leaves.tree_start[1]] >= 0)
    perturb(sim.state, {"leaf_vertex_pos": 0.005, "leaf_vertex_vel": 0.05, "bone_matrix": 0.002}, seed=7)
    springs_only = lambda m, p, st: leaves.integrate(m, replace(p, leaf_strain_limit=0.0, leaf_petiole_slack=-1.0), st)
    device, reference = on_both(sim, springs_only)
    assert_fields_close(device, reference, {"leaf_vertex_pos": 2e-5, "leaf_vertex_vel": 2e-3})
    # the limiter leaves the carried leaves as they are, on both
    perturb(sim.state, {"leaf_vertex_pos": 0.01}, seed=9)
    rows = slice(sim.build.leaf_vertices.tree_start[1], sim.build.leaf_vertices.tree_start[2])
    before = sim.state.host("leaf_vertex_pos")[rows]
    dt = sim.params.dt / sim.params.leaf_substeps
    device, reference = on_both(sim, leaves.limit, dt, 0.5)
    for state in (device, reference):
        np.testing.assert_array_equal(state.host("leaf_vertex_pos")[rows], before)
    fine = slice(0, sim.build.leaf_vertices.tree_start[1])
    assert_mostly_close(device.host("leaf_vertex_pos")[fine], reference.host("leaf_vertex_pos")[fine], 1e-4, 2e-2)


def test_a_coarse_trees_leaves_ride_on_their_twigs(lod_sim):
    """After steps, every leaf vertex of the coarse tree is where its twig's bone carries its
    rest position, and moves with the bone's velocity; the full-resolution tree's leaves do not."""
    sim, b = lod_sim, lod_sim.build
    for _ in range(3):
        sim.step()
    topo, s = sim.topology, sim.state
    pos, vel = s.host("leaf_vertex_pos"), s.host("leaf_vertex_vel")
    matrix, before = s.host("bone_matrix"), s.host("bone_matrix", back=True)
    tmpl = b.forest.templates[0]
    for tree in (0, 1):
        rows = slice(b.leaf_vertices.tree_start[tree], b.leaf_vertices.tree_start[tree + 1])
        bone = b.bones.tree_start[tree] + tmpl.leaf_bone[tmpl.leaf_vertex_leaf]
        rest = topo.leaf_rest_positions[rows].astype(np.float64)
        carry = lambda m: np.einsum("nij,nj->ni", m.reshape(-1, 3, 4)[bone][:, :, :3].astype(np.float64), rest) \
            + m.reshape(-1, 3, 4)[bone][:, :, 3]
        gap = np.abs(pos[rows] - carry(matrix)).max()
        if tree == 1:
            assert gap < 1e-5
            np.testing.assert_allclose(vel[rows], (carry(matrix) - carry(before)) / sim.params.dt, atol=2e-3)
        else:
            assert gap > 1e-4


def test_the_paper_forest_with_lod_is_the_paper_forest():
    """scenes/paper_forest_lod.toml is scenes/paper_forest.toml (the benchmark) with
    lod.enabled, and nothing else changed."""
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent / "scenes"
    full, lod = clsway.load_scene(root / "paper_forest.toml"), clsway.load_scene(root / "paper_forest_lod.toml")
    assert lod.lod.enabled and not full.lod.enabled
    a, b = full.to_dict(), lod.to_dict()
    for data in (a, b):
        del data["lod"], data["scene"]["name"]
    assert a == b


@pytest.mark.parametrize("scaled", [True, False], ids=["k_link/4", "k_link"])
def test_a_coarse_lattice_bends_under_a_force_field_as_the_full_one(scaled):
    """A force field given in metres (the wind's: a bump 0.6 m wide, pushing along x) on a
    pinned box, at equilibrium: at edge 2h with k_link / 4 (lod.link_scale) the displacement at
    the corners both lattices share is the full lattice's (within 15%); with the full k_link the
    coarse box is four times stiffer per metre and bends far less (0.32)."""
    from clsway.backend import NumpyBackend
    from clsway.lattice import box_lattice
    from test_lattice_physics import OneTree
    out = {}
    for h, n in ((0.25, 16), (0.5, 8)):
        sim = OneTree(NumpyBackend(), box_lattice(n, n // 2, n, h), k_tether=10.0)
        x = sim.lat.particle_rest.astype(np.float64)
        bump = 4.0 * np.exp(-np.sum((x - [2.0, 1.5, 2.0]) ** 2, axis=1) / (2 * 0.6 ** 2))
        sim.state.write("particle_force_big", np.c_[bump, 0 * bump, 0 * bump].astype(np.float32))
        if h == 0.5 and scaled:
            sim.model.write("tree_link_scale", lod.link_scale(np.array([1])))
        lattice.relax(sim.model, sim.params, sim.state, 200)
        out[h] = {tuple(np.round(p / 0.5).astype(int)): u for p, u in zip(x, sim.state.host("particle_pos")[:, 0] - x[:, 0])}
    shared = sorted(set(out[0.25]) & set(out[0.5]))
    fine, coarse = np.array([out[0.25][k] for k in shared]), np.array([out[0.5][k] for k in shared])
    assert fine.max() > 0.01  # it bends (4 m/s^2 over k_tether 10 at most: the links spread the push)
    ratio = np.linalg.norm(coarse) / np.linalg.norm(fine)
    if scaled:
        assert abs(ratio - 1) < 0.15 and np.linalg.norm(coarse - fine) < 0.2 * np.linalg.norm(fine), ratio
    else:
        assert ratio < 0.75, ratio
