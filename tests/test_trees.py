import numpy as np
import pytest

from clsway.trees import generate
from clsway.trees.template import SPRING_BEND, SPRING_SHEAR, SPRING_STRUCTURAL, grid_leaf_topology

PAPER_BRANCH_POLYGONS, PAPER_LEAF_POLYGONS = 14_640, 17_304


def test_default_broadleaf_matches_the_papers_tree(broadleaf):
    c = broadleaf.counts()
    assert abs(c["branch_polygons"] / PAPER_BRANCH_POLYGONS - 1) <= 0.10, c
    assert abs(c["leaf_polygons"] / PAPER_LEAF_POLYGONS - 1) <= 0.10, c
    assert c["branch_triangles"] == 2 * c["branch_polygons"]
    assert len(broadleaf.leaf_triangles) == 2 * c["leaf_polygons"]


def test_conifer_is_a_different_tree(conifer, broadleaf):
    assert conifer.counts()["leaves"] > 1000
    assert conifer.bone_count > 500
    extent = conifer.leaf_vertex_rest.max(0) - conifer.leaf_vertex_rest.min(0)
    assert extent[1] > extent[0]  # taller than wide: a cone
    assert conifer.counts() != broadleaf.counts()


@pytest.mark.parametrize("preset", ["broadleaf", "conifer"])
def test_same_seed_same_bytes_other_seed_other_tree(preset):
    a, b, c = generate(preset, seed=5), generate(preset, seed=5), generate(preset, seed=6)
    for name, array in a.arrays().items():
        assert array.tobytes() == getattr(b, name).tobytes(), name
    assert a.branch_vertex_rest.shape != c.branch_vertex_rest.shape or not np.array_equal(a.branch_vertex_rest, c.branch_vertex_rest)
    assert not np.array_equal(a.leaf_vertex_rest[:10], c.leaf_vertex_rest[:10])


def test_leaves_draw_from_their_own_stream():
    a = generate("broadleaf", seed=3)
    b = generate("broadleaf", seed=3, leaf_grid=(4, 6), leaf_length=0.2)
    for name in ("branch_vertex_rest", "branch_triangles", "bone_head", "bone_tail", "bone_parent", "branch_vertex_weights"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert b.counts()["leaf_polygons"] == a.leaf_count * 3 * 5


def test_bones_are_a_hierarchy_with_the_trunk_first(broadleaf):
    t = broadleaf
    assert t.bone_parent[0] == -1 and np.all(t.bone_parent[1:] >= 0)
    assert np.all(t.bone_parent[1:] < np.arange(1, t.bone_count))
    assert np.allclose(t.bone_head[0], 0)
    # A child's head lies on its parent bone's segment (it grows out of it), or at its tail.
    child = np.arange(1, t.bone_count)
    p = t.bone_parent[child]
    a, b, x = t.bone_head[p].astype(float), t.bone_tail[p].astype(float), t.bone_head[child].astype(float)
    s = np.clip(np.sum((x - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0, 1)
    assert np.max(np.linalg.norm(a + (b - a) * s[:, None] - x, axis=1)) < 1e-4


def test_skin_weights(broadleaf):
    w, bones = broadleaf.branch_vertex_weights, broadleaf.branch_vertex_bones
    assert w.shape[1] == 4 and np.allclose(w.sum(1), 1, atol=1e-6) and w.min() >= 0
    assert bones.min() >= 0 and bones.max() < broadleaf.bone_count
    # Every branch vertex lies near one of its bones (a skinned cylinder hugs its skeleton).
    top = bones[np.arange(len(w)), np.argmax(w, 1)]
    a, b = broadleaf.bone_head[top].astype(float), broadleaf.bone_tail[top].astype(float)
    v = broadleaf.branch_vertex_rest.astype(float)
    s = np.clip(np.sum((v - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0, 1)
    d = np.linalg.norm(a + (b - a) * s[:, None] - v, axis=1)
    assert d.max() < 1.0  # metres; the flared trunk base is the widest


@pytest.mark.parametrize("nu, nv", [(2, 2), (3, 4), (4, 6)])
def test_leaf_grid_springs(nu, nv):
    pairs, kinds, tris, weights = grid_leaf_topology(nu, nv)
    structural = nu * (nv - 1) + nv * (nu - 1)
    shear = 2 * (nu - 1) * (nv - 1)
    bend = nu * max(nv - 2, 0) + nv * max(nu - 2, 0)
    assert (kinds == SPRING_STRUCTURAL).sum() == structural
    assert (kinds == SPRING_SHEAR).sum() == shear
    assert (kinds == SPRING_BEND).sum() == bend
    assert len({tuple(sorted(p)) for p in pairs}) == len(pairs)
    assert len(tris) == 2 * (nu - 1) * (nv - 1)
    assert weights[:nu].tolist() == [1.0] * nu and weights[-nu:].tolist() == [0.0] * nu
    assert np.all(np.diff(weights.reshape(nv, nu)[:, 0]) < 0)


def test_leaf_arrays_are_consistent(broadleaf):
    t = broadleaf
    p = t.leaf_vertex_rest.astype(np.float64)
    length = np.linalg.norm(p[t.spring_pair[:, 0]] - p[t.spring_pair[:, 1]], axis=1)
    np.testing.assert_allclose(t.spring_weight, 0.5 * (t.leaf_vertex_weight[t.spring_pair[:, 0]] + t.leaf_vertex_weight[t.spring_pair[:, 1]]))
    assert length.min() > 0
    assert t.leaf_vertex_petiole.sum() == t.leaf_count * 3
    np.testing.assert_array_equal(t.leaf_vertex_weight[t.leaf_vertex_petiole == 1], 1.0)
    # Each petiole row sits next to the twig it is attached to (the segment of its bone).
    first = t.leaf_vertex_start[:-1]
    head, tail = t.bone_head[t.leaf_bone].astype(np.float64), t.bone_tail[t.leaf_bone].astype(np.float64)
    seg = tail - head
    u = np.clip(np.einsum("nk,nk->n", p[first + 1] - head, seg) / np.einsum("nk,nk->n", seg, seg), 0, 1)
    gap = np.linalg.norm(p[first + 1] - (head + seg * u[:, None]), axis=1)
    assert gap.max() < 0.1
    assert 0.1 < t.leaf_length_median < 0.15


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown tree preset 'oak'"):
        generate("oak")
    with pytest.raises(ValueError, match="at least 2 x 2"):
        generate("broadleaf", leaf_grid=(1, 3))
