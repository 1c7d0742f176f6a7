import math

import numpy as np
import pytest

from clsway.lattice import NEIGHBOR_OFFSETS, NEIGHBOR_REST, build_lattice


@pytest.fixture(scope="module")
def lattice(broadleaf):
    return build_lattice(broadleaf)


def test_neighbor_offsets():
    assert len(NEIGHBOR_OFFSETS) == 26
    assert [int((np.abs(o)).sum()) for o in NEIGHBOR_OFFSETS].count(1) == 6
    assert np.allclose(sorted(set(NEIGHBOR_REST.round(5))), [1, math.sqrt(2), math.sqrt(3)], atol=1e-5)


def test_voxel_edge_is_one_leaf(lattice, broadleaf):
    assert lattice.h == pytest.approx(broadleaf.leaf_length_median)
    assert 60 <= max(lattice.dims) <= 160  # the paper's 100 voxels per tree, give or take


@pytest.mark.parametrize("kind", ["leaf_vertex", "bone_tip"])
def test_every_point_registered_to_a_corner_of_its_voxel(lattice, broadleaf, kind):
    points = broadleaf.leaf_vertex_rest if kind == "leaf_vertex" else broadleaf.bone_tail
    particle = getattr(lattice, f"{kind}_particle")
    R = getattr(lattice, f"{kind}_R")
    assert len(particle) == len(points) and particle.min() >= 0
    h = lattice.h
    voxel = np.clip(np.floor((points - lattice.origin) / h).astype(int), 0, np.array(lattice.dims) - 1)
    assert R.min() >= 0 and R.max() <= h * math.sqrt(3)
    assert R.max() <= h * math.sqrt(3) / 2 + 1e-5  # the nearest corner is at most half a diagonal away
    # The point is inside its voxel, the particle is one of that voxel's corners, R is their distance.
    local = (points - lattice.origin) / h
    assert np.all(local >= voxel - 1e-4) and np.all(local <= voxel + 1 + 1e-4)
    corner = lattice.particle_ijk[particle]
    assert np.all((corner - voxel >= 0) & (corner - voxel <= 1))
    np.testing.assert_allclose(np.linalg.norm(points - lattice.particle_rest[particle], axis=1), R, atol=1e-5)
    # ... and the nearest of the eight.
    for o in np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T:
        other = lattice.origin + (voxel + o) * h
        assert np.all(np.linalg.norm(points - other, axis=1) >= R - 1e-5)


def test_neighbor_table_is_symmetric_and_at_rest_distance(lattice):
    nb = lattice.particle_neighbors
    P = lattice.particle_count
    for k, o in enumerate(NEIGHBOR_OFFSETS):
        back = int(np.flatnonzero((NEIGHBOR_OFFSETS == -o).all(1))[0])
        has = np.flatnonzero(nb[:, k] >= 0)
        assert np.all(nb[nb[has, k], back] == has)
        d = np.linalg.norm(lattice.particle_rest[nb[has, k]] - lattice.particle_rest[has], axis=1)
        np.testing.assert_allclose(d, NEIGHBOR_REST[k] * lattice.h, rtol=1e-4)
    assert nb.max() < P


def test_sparse_lattice_holds_geometry_plus_shell(broadleaf):
    thin, thick = build_lattice(broadleaf, shell=0), build_lattice(broadleaf, shell=2)
    assert thin.particle_count < thick.particle_count
    dense = np.prod(np.array(thick.dims) + 1)
    assert thick.particle_count < 0.5 * dense  # sparse: the box is mostly air
    # With a shell of 1, every particle a leaf vertex registers to has all 26 neighbours.
    one = build_lattice(broadleaf, shell=1)
    assert np.all(one.particle_neighbors[one.leaf_vertex_particle] >= 0)


def test_bottom_layer_pinned(lattice):
    assert lattice.particle_pinned.sum() > 0
    np.testing.assert_array_equal(lattice.particle_pinned == 1, lattice.particle_ijk[:, 1] == 0)


def test_voxel_size_override(broadleaf):
    coarse = build_lattice(broadleaf, voxel_size=0.5)
    assert coarse.h == 0.5 and coarse.particle_count < 20000
    assert coarse.leaf_vertex_R.max() <= 0.5 * math.sqrt(3) / 2 + 1e-5


def test_a_lattice_too_large_for_the_noise_key_is_a_scene_error():
    """Named by file and key, exit 2 from the command line (not a traceback)."""
    import clsway
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], lattice=clsway.LatticeSpec(voxel_size=0.005)).validate()
    with pytest.raises(clsway.SceneError, match=r"lattice.voxel_size: tree template .* its box would be .* raise lattice.voxel_size"):
        clsway.Simulation(scene)


@pytest.mark.parametrize("LATTICE_LANES, runs_on", [(8, 0.6), (16, 0.35)])
def test_block_table_describes_the_neighbours_of_every_lane(lattice, LATTICE_LANES, runs_on):
    """Every block slot not marked for gathering loads lanes first .. first + lanes - 1 and they
    are the present lanes' neighbours; the mask's bits are exactly the present lanes; many slots
    run on (C order along z), which is what the kernel's vector loads rely on for their speed:
    most at 8 lanes, fewer at 16, whose blocks wrap to the next column more often."""
    from clsway.constants import LATTICE_BLOCK_GATHER
    from clsway.lattice import block_table
    nb = lattice.particle_neighbors
    first, present = block_table(nb, LATTICE_LANES)
    P = len(nb)
    assert first.shape == present.shape == (-(-P // LATTICE_LANES), 26)
    padded = -np.ones((len(first) * LATTICE_LANES, 26), np.int64)
    padded[:P] = nb
    lanes = padded.reshape(len(first), LATTICE_LANES, 26)
    bits = ((present[:, None, :].astype(np.int64) >> np.arange(LATTICE_LANES)[None, :, None]) & 1) == 1
    np.testing.assert_array_equal(bits, lanes >= 0)
    runs = first != LATTICE_BLOCK_GATHER
    expect = first[:, None, :] + np.arange(LATTICE_LANES)[None, :, None]
    assert np.all(np.where(bits & runs[:, None, :], lanes == expect, True))
    assert np.all(first[runs] >= 0) and np.all(first[runs] + LATTICE_LANES <= P)
    assert runs_on < runs[present > 0].mean() < 1.0


def test_neighbor_table_is_the_grid_read_at_every_offset():
    """Against the definition, neighbour by neighbour with bounds checks, on a random grid whose
    cells touch every face of the box (where the padding stands in for the checks)."""
    from clsway.lattice import neighbor_table
    rng = np.random.default_rng(3)
    index = -np.ones((5, 7, 4), np.int32)
    occupied = rng.random(index.shape) < 0.6
    index[occupied] = np.arange(occupied.sum())
    ijk = np.argwhere(occupied).astype(np.int32)
    want = np.full((len(ijk), len(NEIGHBOR_OFFSETS)), -1, np.int32)
    for n, cell in enumerate(ijk):
        for k, offset in enumerate(NEIGHBOR_OFFSETS):
            c = cell + offset
            if np.all(c >= 0) and np.all(c < index.shape):
                want[n, k] = index[tuple(c)]
    got = neighbor_table(ijk, index)
    assert got.dtype == np.int32 and (ijk.min(0) == 0).all() and (ijk.max(0) == np.array(index.shape) - 1).all()
    np.testing.assert_array_equal(got, want)
