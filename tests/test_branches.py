"""Branches: IK keeps bone lengths (improved) or lets them stretch (paper), children stay on their
parents, a rigid turn skins rigidly, the tree follows its box and comes back with it. (Kernels
against their references: tests/test_stages.py.)"""
from dataclasses import replace

import numpy as np
import pytest

from clsway.stages import branches
from conftest import RUNTIMES
from sim_helpers import IDENTITY, small_scene, small_sim


@pytest.fixture(scope="module", params=[(r, f) for r in RUNTIMES for f in ("improved", "paper")],
                ids=[f"{r.description}-{f}" for r in RUNTIMES for f in ("improved", "paper")])
def sim(request):
    device, fidelity = request.param
    return small_sim(fidelity, device=device)


def rest(sim):
    return sim.model.host("bone_rest_head"), sim.model.host("bone_rest_tail")


def solve_from(sim, targets, return_rate=None, home=None, steps=1):
    """``steps`` solves from the rest pose with the given tip targets (each solve's targets: the
    tips the previous one left); returns (tip_pos, bone_head, bone_matrix)."""
    head0, tail0 = rest(sim)
    s = sim.state
    B = sim.dims["bones"]
    s.write("tip_pos", tail0)
    s.write("bone_head", head0)
    s.write("tip_home", tail0 if home is None else home.astype(np.float32))
    params = sim.params if return_rate is None else replace(sim.params, bone_return_rate=return_rate)
    s.write("tip_target", targets.astype(np.float32))
    for _ in range(steps):
        branches.solve(sim.model, params, s)
        s.write("tip_target", s.host("tip_pos"))
    return s.host("tip_pos"), s.host("bone_head"), s.host("bone_matrix").reshape(B, 3, 4)


def test_lengths_kept_in_improved_and_stretched_in_paper(sim):
    head0, tail0 = rest(sim)
    targets = tail0 + np.random.default_rng(2).normal(scale=0.05, size=tail0.shape)
    tip, head, M = solve_from(sim, targets, return_rate=0.0)
    length = np.linalg.norm(tip - head, axis=1) / np.linalg.norm(tail0 - head0, axis=1)
    if sim.params.bone_keep_length:
        np.testing.assert_allclose(length, 1.0, atol=1e-4)
    else:
        assert np.abs(length - 1).max() > 0.05
        np.testing.assert_allclose(tip, targets, atol=1e-4)  # every tail goes where its effector is
    # Children stay attached: each head is where the parent carries the child's rest head.
    parent = sim.model.host("template_bone_parent")
    child = np.flatnonzero(parent >= 0)
    carried = np.einsum("nij,nj->ni", M[parent[child]][:, :, :3], head0[child]) + M[parent[child]][:, :, 3]
    np.testing.assert_allclose(head[child], carried, atol=1e-4)


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_rigid_turn_of_the_whole_tree_skins_rigidly(device):
    sim = small_sim("improved", device=device)
    head0, tail0 = rest(sim)
    base = head0[0]
    a = np.radians(4.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    turned = (tail0 - base) @ R.T + base
    # one FABRIK pass per step: it converges over the steps (targets held at the turned tips)
    s = sim.state
    s.write("tip_pos", tail0)
    s.write("bone_head", head0)
    params = replace(sim.params, bone_return_rate=0.0)
    for _ in range(60):
        s.write("tip_target", turned.astype(np.float32))
        branches.solve(sim.model, params, s)
    np.testing.assert_allclose(s.host("tip_pos"), turned, atol=2e-3)
    branches.skin(sim.model, sim.params, s)
    rest_vertices = sim.model.host("branch_vertex_rest")
    rigid = (rest_vertices - base) @ R.T + base
    # rooted: the trunk's foot keeps its share of the rest pose, from all of it at the ground to
    # none at bones.root_height up; everything above turns rigidly
    m = sim.model
    t = m.host("tree_template_branch_vertex_start")[m.host("branch_vertex_tree")] + np.arange(len(rest_vertices)) \
        - m.host("tree_branch_vertex_start")[m.host("branch_vertex_tree")]
    anchor = m.host("template_branch_vertex_anchor")[t][:, None]
    height = rest_vertices[:, 1] - base[1]
    assert np.all(anchor[height <= 0] == 1) and np.all(anchor[height >= sim.scene.bones.root_height] == 0)
    assert 0 < np.count_nonzero(anchor) < len(anchor)
    np.testing.assert_allclose(s.host("branch_vertex_pos"), rigid + anchor * (rest_vertices - rigid), atol=5e-3)
    ground = height <= 0.10
    assert np.abs(s.host("branch_vertex_pos")[ground] - rest_vertices[ground]).max() < 2e-3 < \
        np.abs(rigid[ground] - rest_vertices[ground]).max()


def test_skin_of_identity_matrices_is_the_rest_pose(sim):
    sim.state.write("bone_matrix", np.tile(IDENTITY, (sim.dims["bones"], 1)))
    branches.skin(sim.model, sim.params, sim.state)
    np.testing.assert_allclose(sim.state.host("branch_vertex_pos"), sim.model.host("branch_vertex_rest"), atol=2e-6)


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_tree_follows_its_box(device):
    """Displace the home of every tip by a smooth bend: the tips settle there (lengths kept)."""
    sim = small_sim("improved", device=device)
    head0, tail0 = rest(sim)
    y = tail0[:, 1]
    home = tail0 + np.stack([0.02 * (y / y.max()) ** 2, 0 * y, 0 * y], 1)
    tip, _, _ = solve_from(sim, tail0, home=home, steps=400)
    moved = tip[:, 0] - tail0[:, 0]
    top = y > 0.8 * y.max()
    assert np.median(moved[top]) > 0.6 * 0.02 * 0.8 ** 2


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_bones_bend_with_a_bent_box_and_come_back_with_it(device):
    """The whole chain: the lattice bent by 20 cm at the top and released (no noise) moves the tips
    (F = a/R, IK, and the return spring towards the rest tip moved with its voxel particle); the
    crown leans with the box, then the tether brings box and bones back together. Measured: lean
    9.9 cm, 5% of it left after 4 s; without the return spring 5.2 cm and 28% left (both checks
    fail)."""
    import clsway
    scene = small_scene("improved")
    scene.noise.amplitude = 0.0
    sim = clsway.Simulation(scene, device=device)
    sim.start()  # (the settle before the first step would bring the box to equilibrium: bend it after)
    rest_p = sim.model.host("particle_rest")
    y = rest_p[:, 1]
    bend = np.zeros_like(rest_p)
    bend[:, 0] = 0.2 * (y / y.max()) ** 2
    sim.state.write("particle_pos", rest_p + bend)
    _, tail0 = rest(sim)
    top = tail0[:, 1] > 0.8 * tail0[:, 1].max()
    lean = []
    eighth = round(0.125 / sim.scene.dt)  # steps
    for step in range(32 * eighth):  # 4 s
        sim.step()
        if step % eighth == eighth - 1:
            lean.append(np.median(sim.state.host("tip_pos")[top, 0] - tail0[top, 0]))
    lean = np.abs(np.array(lean))
    assert lean.max() > 0.07            # the crown followed the box (its top moved by 20 cm)
    assert lean[-4:].max() < 0.2 * lean.max()  # and came back with it
