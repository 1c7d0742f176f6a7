"""Branches stage: effector drive, IK (FABRIK keeping lengths / paper stretching), SSD."""
import numpy as np
import pytest

from clsway import ops
from clsway.reference import branches as ref
from sim_helpers import host, small_sim


@pytest.fixture(scope="module", params=["improved", "paper"])
def sim(request):
    return small_sim(request.param)


def state(sim):
    B = sim.bones.count
    return {"head0": host(sim, sim.bone_rest_head, B), "tail0": host(sim, sim.bone_rest_tail, B)}


def test_drive_matches_reference(sim):
    rt, m, B, P = sim.rt, sim.model, sim.bones.count, sim.particle_count
    rng = np.random.default_rng(1)
    accel = rng.normal(scale=3, size=(P, 3)).astype(np.float32)
    prest = host(sim, sim.particle_rest, P)
    ppos = prest + rng.normal(scale=0.05, size=(P, 3)).astype(np.float32)
    tail0 = state(sim)["tail0"]
    tip_vel = rng.normal(scale=0.1, size=(B, 3)).astype(np.float32)
    d_vel, d_target, d_home = rt.to_device(tip_vel), rt.empty(B * 12), rt.empty(B * 12)
    r_min = 0.0 if sim.paper else 0.25
    ops.branches_drive(rt, B, 0.01, r_min, 2.0, sim.dev["bones.tree"], sim.dev["bones.start"], sim.dev["bones.template_start"],
                       sim.dev["particles.start"], sim.dev["tree_scale"], sim.dev["tree_h"], sim.dev["tip_particle"],
                       sim.dev["tip_R"], rt.to_device(accel), rt.to_device(ppos), sim.particle_rest, sim.bone_rest_tail,
                       rt.to_device(tail0), d_vel, d_target, d_home)
    want_vel, want_target, want_home = tip_vel.copy(), np.zeros_like(tip_vel), np.zeros_like(tip_vel)
    ref.branches_drive(0.01, r_min, 2.0, m["bones.tree"], m["bones.start"], m["bones.template_start"], m["particles.start"],
                       m["tree_scale"], m["tree_h"], m["tip_particle"], m["tip_R"], accel, ppos, prest, tail0,
                       tail0, want_vel, want_target, want_home)
    np.testing.assert_allclose(host(sim, d_vel, B), want_vel, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(host(sim, d_target, B), want_target, atol=1e-5)
    np.testing.assert_allclose(host(sim, d_home, B), want_home, atol=1e-5)
    # Home is the rest tip carried by its particle's displacement: the tree deforms with its box.
    p = m["tip_particle"]
    np.testing.assert_allclose(want_home - tail0, (ppos - prest)[p], atol=1e-5)


def solve(sim, targets, tips, heads, matrices, return_rate, dt=0.01, device=True, home=None):
    """One solve from the given state (home: where the return spring pulls, default the rest
    tips); returns (tip_pos, bone_head, bone_matrix, tip_vel)."""
    rt, m, B = sim.rt, sim.model, sim.bones.count
    s = state(sim)
    home = s["tail0"] if home is None else home
    keep = 0 if sim.paper else 1
    if device:
        d = [rt.to_device(a.astype(np.float32)) for a in (targets, tips, heads, matrices)]
        d_sum, d_vel = rt.empty(B * 16), rt.empty(B * 12)
        ops.branches_solve(rt, sim.forest.tree_count, dt, return_rate, keep, sim.dev["bones.start"],
                           sim.dev["bones.template_start"], sim.dev["bone_parent"], sim.bone_rest_head,
                           sim.bone_rest_tail, rt.to_device(home.astype(np.float32)), d[0], d_sum, d[1], d_vel, d[2], d[3])
        return host(sim, d[1], B), host(sim, d[2], B), host(sim, d[3], B, 12), host(sim, d_vel, B)
    targets, tips, heads, matrices = (a.astype(np.float64).copy() for a in (targets, tips, heads, matrices))
    vel, bsum = np.zeros((B, 3)), np.zeros((B, 4))
    ref.branches_solve(dt, return_rate, keep, m["bones.start"], m["bones.template_start"], m["bone_parent"],
                       s["head0"], s["tail0"], home.astype(np.float64), targets, bsum, tips, vel, heads, matrices)
    return tips, heads, matrices, vel


def perturbed(sim, scale=0.03, seed=2):
    s = state(sim)
    rng = np.random.default_rng(seed)
    B = sim.bones.count
    identity = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float64), (B, 1))
    return s["tail0"] + rng.normal(scale=scale, size=(B, 3)), s["tail0"].copy(), s["head0"].copy(), identity


def test_solve_matches_reference(sim):
    targets, tips, heads, mats = perturbed(sim)
    got = solve(sim, targets, tips, heads, mats, 3.0)
    want = solve(sim, targets, tips, heads, mats, 3.0, device=False)
    # f32 world coordinates (~12 m) give a short bone's direction an error of eps32 * 12 m / length:
    # compare tips and heads in metres, matrices by their rotation part and by where they carry
    # the bone's own rest head and tail.
    np.testing.assert_allclose(got[0], want[0], atol=2e-4, err_msg="tip_pos")
    np.testing.assert_allclose(got[1], want[1], atol=2e-4, err_msg="bone_head")
    np.testing.assert_allclose(got[3], want[3], atol=2e-2, err_msg="tip_vel (m/s, = dx/dt)")
    g, w = got[2].reshape(-1, 3, 4), want[2].reshape(-1, 3, 4)
    np.testing.assert_allclose(g[:, :, :3], w[:, :, :3], atol=1e-3, err_msg="bone_matrix rotation")
    s = state(sim)
    for end in ("head0", "tail0"):
        carry = lambda M: np.einsum("nij,nj->ni", M[:, :, :3], s[end]) + M[:, :, 3]
        np.testing.assert_allclose(carry(g), carry(w), atol=3e-4, err_msg=f"bone_matrix applied to {end}")


def test_lengths_kept_in_improved_and_stretched_in_paper(sim):
    s = state(sim)
    targets, tips, heads, mats = perturbed(sim, scale=0.05)
    tip, head, solved, _ = solve(sim, targets, tips, heads, mats, 0.0)
    length = np.linalg.norm(tip - head, axis=1) / np.linalg.norm(s["tail0"] - s["head0"], axis=1)
    if sim.paper:
        assert np.abs(length - 1).max() > 0.05
        np.testing.assert_allclose(tip, targets, atol=1e-4)  # every tail goes where its effector is
    else:
        np.testing.assert_allclose(length, 1.0, atol=1e-4)
    # Children stay attached: each head is where the parent carries the child's rest head.
    m = sim.model
    child = np.flatnonzero(m["bone_parent"] >= 0)
    parent = m["bone_parent"][child]
    M = solved.reshape(-1, 3, 4)
    carried = np.einsum("nij,nj->ni", M[parent][:, :, :3], s["head0"][child]) + M[parent][:, :, 3]
    np.testing.assert_allclose(head[child], carried, atol=1e-4)


def test_rigid_turn_of_the_whole_tree_skins_rigidly():
    sim = small_sim("improved")
    s = state(sim)
    base = s["head0"][0]
    a = np.radians(4.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    turned = (s["tail0"] - base) @ R.T + base
    B = sim.bones.count
    identity = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float64), (B, 1))
    tips, heads, mats = s["tail0"].copy(), s["head0"].copy(), identity
    for _ in range(60):  # one FABRIK pass per step: it converges over the steps
        tips, heads, mats, _ = solve(sim, turned, tips, heads, mats, 0.0)
    np.testing.assert_allclose(tips, turned, atol=2e-3)
    rt, Nb = sim.rt, sim.branch_vertex_count
    out = rt.empty(Nb * 12)
    ops.branches_skin(rt, Nb, sim.dev["branch_vertices.tree"], sim.dev["branch_vertices.start"],
                      sim.dev["branch_vertices.template_start"], sim.dev["bones.start"], sim.dev["skin_bones"],
                      sim.dev["skin_weights"], rt.to_device(mats.astype(np.float32)), sim.branch_rest, out)
    rest = host(sim, sim.branch_rest, Nb)
    np.testing.assert_allclose(host(sim, out, Nb), (rest - base) @ R.T + base, atol=5e-3)


def test_skin_matches_reference(sim):
    rng = np.random.default_rng(5)
    B, Nb, m, rt = sim.bones.count, sim.branch_vertex_count, sim.model, sim.rt
    mats = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32), (B, 1))
    mats += rng.normal(scale=0.02, size=mats.shape).astype(np.float32)
    out = rt.empty(Nb * 12)
    ops.branches_skin(rt, Nb, sim.dev["branch_vertices.tree"], sim.dev["branch_vertices.start"],
                      sim.dev["branch_vertices.template_start"], sim.dev["bones.start"], sim.dev["skin_bones"],
                      sim.dev["skin_weights"], rt.to_device(mats), sim.branch_rest, out)
    rest = host(sim, sim.branch_rest, Nb)
    want = ref.branches_skin(m["branch_vertices.tree"], m["branch_vertices.start"], m["branch_vertices.template_start"],
                             m["bones.start"], m["skin_bones"], m["skin_weights"], mats, rest)
    np.testing.assert_allclose(host(sim, out, Nb), want, atol=2e-5 * 20)


def test_angular_spring_brings_the_tree_back():
    sim = small_sim("improved")
    s = state(sim)
    targets, tips, heads, mats = perturbed(sim, scale=0.1)
    tips, heads, mats, _ = solve(sim, targets, tips, heads, mats, 3.0)
    first = np.abs(tips - s["tail0"]).max()
    for _ in range(300):  # 3 s with no drive: targets = where the tips are
        tips, heads, mats, _ = solve(sim, tips, tips, heads, mats, 3.0)
    assert np.abs(tips - s["tail0"]).max() < 0.1 * first


def test_tree_follows_its_box():
    """Displace the home of every tip by a smooth bend: the tips settle there (lengths kept)."""
    sim = small_sim("improved")
    s = state(sim)
    y = s["tail0"][:, 1]
    home = s["tail0"] + np.stack([0.02 * (y / y.max()) ** 2, 0 * y, 0 * y], 1)
    B = sim.bones.count
    identity = np.tile(np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float64), (B, 1))
    tips, heads, mats = s["tail0"].copy(), s["head0"].copy(), identity
    for _ in range(400):
        tips, heads, mats, _ = solve(sim, tips, tips, heads, mats, 3.0, home=home)
    moved = tips[:, 0] - s["tail0"][:, 0]
    top = y > 0.8 * y.max()
    assert np.median(moved[top]) > 0.6 * 0.02 * 0.8 ** 2
