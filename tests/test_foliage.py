"""kernels/foliage.cl against its NumPy twin, and the foliage's one-time build.

Tolerance: both place in float32; the kernel sums the anchor in another order and fuses some
multiply-adds, so a vertex may differ by a few float32 steps of the largest intermediate, the
position itself (a few metres here): atol 64 * eps32 * scale. The copies a level of detail removes
(NaN) are the same ones, exactly."""
import types

import numpy as np
import pytest
from clsway.render.foliage import Foliage, LeafLod, _argmax_per

from clsway.backend import NumpyBackend
from clsway.runtime import get_backend


def _topology(template, shuffle=False):
    """A template's leaves as a topology; ``shuffle``: its vertices out of leaf order (OBJ leaves)."""
    order = np.random.default_rng(0).permutation(len(template.leaf_vertex_leaf)) if shuffle else slice(None)
    return types.SimpleNamespace(leaf_vertex_leaf=template.leaf_vertex_leaf[order],
                                 leaf_rest_positions=template.leaf_vertex_rest[order],
                                 leaf_vertex_petiole=template.leaf_vertex_petiole[order])


def _moved(rest):
    """A frame: the rest pose bent and shifted, so that every leaf's frame turns."""
    p = rest.astype(np.float64)
    return (p + np.stack([0.05 * p[:, 1] ** 2, 0.1 * np.sin(p[:, 0]), 0.02 * p[:, 2]], 1) + [3.0, 0.5, -2.0]).astype(np.float32)


@pytest.mark.parametrize("shuffle", [False, True], ids=["grid leaves", "vertices out of leaf order"])
@pytest.mark.parametrize("lod", [False, True], ids=["every copy", "level of detail"])
def test_the_kernel_places_as_its_twin_does(conifer, shuffle, lod):
    top = _topology(conifer, shuffle)
    frame = _moved(top.leaf_rest_positions)
    level = LeafLod(frame.mean(0) + [0.0, 0.0, 30.0], 300.0, 2.0) if lod else None
    device = Foliage(top, copies=4, spread=0.2, seed=1, size=1.6, backend=get_backend()).positions(frame, level)
    twin = Foliage(top, copies=4, spread=0.2, seed=1, size=1.6, backend=NumpyBackend()).positions(frame, level)
    assert device.dtype == twin.dtype == np.float32 and device.shape == (4 * len(frame), 3)
    gone = np.isnan(twin)
    assert np.array_equal(np.isnan(device), gone)
    if lod:
        assert 0 < gone.any(1).mean() < 0.75  # some copies shrank away, never the leaf itself
    assert not gone[:len(frame)].any()
    scale = np.abs(twin[~gone]).max()
    np.testing.assert_allclose(device[~gone], twin[~gone], rtol=0, atol=64 * np.finfo(np.float32).eps * scale)


def test_argmax_per_group_picks_the_last_of_ties_as_a_lexsort_did():
    rng = np.random.default_rng(2)
    group = np.repeat(np.arange(500), 7)
    value = rng.integers(0, 3, len(group)).astype(float)
    for order in (np.arange(len(group)), rng.permutation(len(group))):
        g, v = group[order], value[order]
        lexsort = np.lexsort((v, g))
        expected = lexsort[np.searchsorted(g[lexsort], np.arange(500), side="right") - 1]
        assert np.array_equal(_argmax_per(g, v, 500), expected)
    with pytest.raises(ValueError, match="leaves without vertices"):
        _argmax_per(np.array([0, 0, 2]), np.zeros(3), 3)
