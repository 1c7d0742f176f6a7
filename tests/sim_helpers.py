"""Shared by the stage tests: small simulations, seeded perturbations of their state, and one
stage run on two backends from the same state."""
import numpy as np

import clsway
from clsway.backend import NumpyBackend
from clsway.scene import WindSpec, WindStageSpec

IDENTITY = np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0], np.float32)


def small_scene(fidelity="improved", wind=False, gust=0.0, seed=4, **leaf_keys):
    """One conifer (82k voxel particles, 18k leaf vertices); with ``wind``, a path through its crown."""
    winds = [WindSpec(points=[(-10, 6, 0), (10, 6, 0)], coupling=0.5,
                      stages=[WindStageSpec(births=60, lifetime=3.0),
                              WindStageSpec(births=2, split_age=0.2, cone=15.0, lifetime=1.0)])] if wind else []
    return clsway.Scene(scene=clsway.SceneInfo(seed=seed, fidelity=fidelity), trees=[clsway.TreeSpec(preset="conifer")],
                        time=clsway.TimeSpec(preroll=0.0), noise=clsway.NoiseSpec(gust_amplitude=gust),
                        leaves=clsway.LeafSpec(**leaf_keys), wind=winds).validate()


def small_sim(fidelity="improved", device=None, wind=False, gust=0.0, **leaf_keys):
    return clsway.Simulation(small_scene(fidelity, wind, gust, **leaf_keys), device=device)


def perturb(state, fields: dict, seed: int) -> None:
    """Add seeded normal noise of the given scale to each named State field."""
    rng = np.random.default_rng(seed)
    for name, scale in fields.items():
        a = state.host(name)
        state.write(name, (a + rng.normal(scale=scale, size=a.shape)).astype(a.dtype))


def on_both(sim, stage, *args):
    """Run ``stage(model, params, state, *args)`` on the simulation's backend and, from a copy of
    the same model and state, on the NumPy reference backend; returns (device state, NumPy state)."""
    reference = NumpyBackend()
    model, state = sim.model.clone(reference), sim.state.clone(reference)
    stage(model, sim.params, state, *args)
    stage(sim.model, sim.params, sim.state, *args)
    return sim.state, state


def assert_fields_close(device, reference, tolerances: dict) -> None:
    """tolerances: field -> atol (0: bit for bit)."""
    for name, atol in tolerances.items():
        got, want = device.host(name), reference.host(name)
        if atol == 0:
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:
            np.testing.assert_allclose(got, want, rtol=0, atol=atol, err_msg=name)


def petiole_gap(sim) -> np.ndarray:
    """(n,) m: how far each petiole-row vertex is, now, from where its twig's bone carries its
    rest position (the point the improved fidelity ties it to)."""
    m, s = sim.model, sim.state
    tree, leaf_of = m.host("leaf_vertex_tree"), sim.topology.leaf_vertex_leaf
    petiole = sim.topology.leaf_vertex_petiole == 1
    tl = m.host("tree_template_leaf_start")[tree] + leaf_of - m.host("tree_leaf_start")[tree]
    bone = m.host("tree_bone_start")[tree] + m.host("template_leaf_bone")[tl]
    M = s.host("bone_matrix").reshape(-1, 3, 4)[bone[petiole]]
    rest = m.host("leaf_vertex_rest")[petiole]
    carried = np.einsum("nij,nj->ni", M[:, :, :3], rest) + M[:, :, 3]
    return np.linalg.norm(s.host("leaf_vertex_pos")[petiole] - carried, axis=1)


def leaf_strain(sim, positions) -> np.ndarray:
    """|L/L0 - 1| of every structural leaf spring of every tree."""
    from clsway.trees.template import SPRING_STRUCTURAL
    f = sim.build.forest
    rest = sim.topology.leaf_rest_positions.astype(np.float64)
    p = np.asarray(positions, np.float64)
    start = sim.model.host("tree_leaf_vertex_start")
    out = []
    for tree, k in enumerate(f.tree_template):
        t = f.templates[k]
        pairs = t.spring_pair[t.spring_kind == SPRING_STRUCTURAL] + start[tree]
        L0 = np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1)
        out.append(np.abs(np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) / L0 - 1))
    return np.concatenate(out)
