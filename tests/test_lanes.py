"""The lattice lanes (Backend.lattice_lanes: 1 on a GPU, 8 or 16 on a CPU) are a speed choice only:
every lane count steps the voxel particles to the same bits."""
import numpy as np
import pytest
from conftest import RUNTIMES

from clsway.constants import LATTICE_LANE_CHOICES


@pytest.fixture(scope="module", params=RUNTIMES, ids=[r.description for r in RUNTIMES])
def runs(request):
    """The same scene, a wind through the crown and gusts, 6 steps at every lane count."""
    from sim_helpers import small_scene

    import clsway
    from clsway.runtime import get_runtime
    scene = small_scene(wind=True, gust=1.5)
    out = {}
    for lanes in LATTICE_LANE_CHOICES:
        sim = clsway.Simulation(scene, device=get_runtime(request.param, lattice_lanes=lanes))
        assert sim.dims["lattice_blocks"] == -(-sim.dims["particles"] // lanes)
        for _ in range(6):
            sim.step()
        out[lanes] = sim
    return out


def test_every_lane_count_gives_the_same_voxel_particles(runs):
    """1 (the particle-by-particle path), 8 (float8) and 16 (float16) lanes, a tree's last block
    partial at 8 and 16: the lattice and the gather give the same bits."""
    assert runs[16].dims["particles"] % 16 > 8  # a partial last block at both widths
    one = runs[1].state
    for lanes in LATTICE_LANE_CHOICES:
        state = runs[lanes].state
        for name in ("particle_pos", "particle_vel", "particle_accel", "particle_force_big", "noise_value"):
            assert np.array_equal(state.host(name), one.host(name)), (lanes, name)
    assert np.abs(one.host("particle_force_big")).max() > 0.1  # the wind did reach the crown


def test_the_trees_push_is_the_same_at_8_and_16_lanes_and_close_at_1(runs):
    """Each tree's push is rounded per 8 particles (TREE_PUSH_LANES; a 16-lane block rounds each
    half), so 8 and 16 lanes push, and flutter the leaves, to the same bits. One lane rounds each
    particle: its push differs by under 1e-3, and its leaves, whose flutter grows with the push, by
    under 0.1 mm after the 6 steps (measured 45 um; the flutter moves them by centimetres)."""
    eight, sixteen, one = runs[8].state, runs[16].state, runs[1].state
    assert np.array_equal(eight.host("tree_push"), sixteen.host("tree_push"))
    assert np.array_equal(eight.host("leaf_vertex_pos"), sixteen.host("leaf_vertex_pos"))
    push8, push1 = eight.host("tree_push"), one.host("tree_push")
    assert push8[0] > 0 and abs(int(push8[0]) - int(push1[0])) <= 0.001 * push8[0]
    np.testing.assert_allclose(one.host("leaf_vertex_pos"), eight.host("leaf_vertex_pos"), rtol=0, atol=1e-4)


@pytest.mark.parametrize("lanes", LATTICE_LANE_CHOICES)
def test_the_push_is_its_reference_at_every_lane_count(runs, lanes):
    from clsway.reference.collide import tree_push_sum
    state = runs[lanes].state
    want = tree_push_sum(state.host("particle_force_big"), runs[lanes].model.host("tree_particle_start"), lanes)
    assert np.array_equal(state.host("tree_push"), want)
