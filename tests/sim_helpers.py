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
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0), noise=clsway.NoiseSpec(gust_amplitude=gust),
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
    reference = NumpyBackend(sim.backend.lattice_lanes)  # the blocks the simulation was cut in
    model, state = sim.model.clone(reference), sim.state.clone(reference)
    stage(model, sim.params, state, *args)
    stage(sim.model, sim.params, sim.state, *args)
    return sim.state, state


def assert_fields_close(device, reference, tolerances: dict) -> None:
    """tolerances: field -> atol, or (atol, rtol); 0: bit for bit."""
    for name, tol in tolerances.items():
        atol, rtol = tol if isinstance(tol, tuple) else (tol, 0.0)
        got, want = device.host(name), reference.host(name)
        if atol == 0 and rtol == 0:
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:
            np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=name)


def assert_mostly_close(got, want, atol, worst, share=1e-3):
    """The limiter's projections and its early exit are thresholds on lengths: where the float32
    length falls on one side and the float64 one on the other, that leaf's vertices move a little
    differently. All but ``share`` of the vertices within ``atol``, every one within ``worst``."""
    err = np.abs(got.astype(np.float64) - want).max(axis=1)
    assert np.mean(err > atol) <= share and err.max() < worst, (np.mean(err > atol), err.max())
