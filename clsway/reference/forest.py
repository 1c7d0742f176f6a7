"""Reference for kernels/forest.cl."""
from __future__ import annotations

import numpy as np


def forest_place(count, place_tree, tree_place_start, tree_template_place_start, tree_transform, template_place_pos,
                 place_pos):
    tree = np.asarray(place_tree[:count], np.int64)
    source = np.asarray(tree_template_place_start, np.int64)[tree] + np.arange(count) - np.asarray(tree_place_start, np.int64)[tree]
    m = np.asarray(tree_transform, np.float32).reshape(-1, 3, 4)[tree]
    p = np.asarray(template_place_pos, np.float32).reshape(-1, 3)[source]
    # Same operation order as affine_apply, in float32, so the kernel matches to the bit.
    x = m[:, :, 0] * p[:, 0:1]
    x = x + m[:, :, 1] * p[:, 1:2]
    x = x + m[:, :, 2] * p[:, 2:3]
    x = x + m[:, :, 3]
    place_pos.reshape(-1, 3)[:count] = x
