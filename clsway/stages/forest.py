"""Rest poses in world space, at build time: every tree's template elements moved by its
transform (kernels/forest.cl)."""
from __future__ import annotations

import numpy as np

from ..fields import Field

LAUNCH_ARGS = {"forest_place": {
    "place_tree": Field(("n",), np.int32, "", "tree of each world element", "forest"),
    "tree_place_start": Field(("trees+1",), np.int32, "", "first world element of each tree", "forest"),
    "tree_template_place_start": Field(("trees",), np.int32, "", "first template element of the tree's template", "forest"),
    "template_place_pos": Field(("template_n", 3), np.float32, "m", "tree-local rest positions", "forest"),
    "place_pos": Field(("n", 3), np.float32, "m", "out: world rest positions", "forest"),
}}

# entity -> (its per-tree index fields, its Model fields filled by placement)
ENTITIES = {
    "particle": ("particle_tree", "tree_particle_start", "tree_template_particle_start"),
    "bone": ("bone_tree", "tree_bone_start", "tree_template_bone_start"),
    "branch_vertex": ("branch_vertex_tree", "tree_branch_vertex_start", "tree_template_branch_vertex_start"),
    "leaf_vertex": ("leaf_vertex_tree", "tree_leaf_vertex_start", "tree_template_leaf_vertex_start"),
}


def place(model, entity: str, template_positions: np.ndarray, out: str) -> None:
    """Fill the Model field ``out`` (world rest positions of ``entity``) from the concatenated
    template positions (V,3) float32."""
    tree, start, template_start = ENTITIES[entity]
    count = model.shape(out)[0]
    source = model.backend.upload(np.ascontiguousarray(template_positions, np.float32))
    model.backend.launch("forest", "forest_place", count, model, place_tree=tree, tree_place_start=start,
                         tree_template_place_start=template_start, template_place_pos=source, place_pos=out)
