"""Reference for kernels/forest.cl."""
from __future__ import annotations

import numpy as np


def forest_place(vertex_tree, tree_vertex_start, tree_template_start, tree_transform, template_pos):
    """World rest positions (N,3) float32 of every vertex; see kernels/forest.cl for shapes."""
    vertex_tree = np.asarray(vertex_tree, np.int64)
    index = np.arange(len(vertex_tree))
    source = np.asarray(tree_template_start, np.int64)[vertex_tree] + index - np.asarray(tree_vertex_start, np.int64)[vertex_tree]
    m = np.asarray(tree_transform, np.float32).reshape(-1, 3, 4)[vertex_tree]
    p = np.asarray(template_pos, np.float32)[source]
    # Same operation order as affine_apply, in float32, so the kernel matches to the bit.
    x = m[:, :, 0] * p[:, 0:1]
    x = x + m[:, :, 1] * p[:, 1:2]
    x = x + m[:, :, 2] * p[:, 2:3]
    x = x + m[:, :, 3]
    return x.astype(np.float32)
