"""What a run hands out: the static topology of the forest, and one Frame per frame."""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class Topology:
    """Everything that never changes during a run, in world space (m). Trees, leaves and voxel
    particles are numbered as in the whole forest (``*_tree``, ``leaf_vertex_leaf``,
    ``*_particle``); a tile's topology holds its own trees only (``tree_index``)."""
    leaf_triangles: np.ndarray         # (Tl,3) int32 into the leaf vertices
    branch_triangles: np.ndarray       # (Tb,3) int32 into the branch vertices
    leaf_rest_positions: np.ndarray    # (Nl,3) float32 m
    branch_rest_positions: np.ndarray  # (Nb,3) float32 m
    leaf_vertex_tree: np.ndarray       # (Nl,) int32 tree index
    branch_vertex_tree: np.ndarray     # (Nb,) int32 tree index
    leaf_vertex_leaf: np.ndarray       # (Nl,) int32 leaf index (forest-wide)
    leaf_vertex_particle: np.ndarray   # (Nl,) int32 voxel particle that drives each leaf vertex
    leaf_vertex_petiole: np.ndarray    # (Nl,) uint8 1 for a leaf's petiole row
    branch_vertex_particle: np.ndarray  # (Nb,) int32 voxel particle of each branch vertex's main bone tip
    tree_template: np.ndarray          # (T,) int32 template of each tree
    tree_transform: np.ndarray         # (T,12) float32 row-major 3x4 template frame -> world
    tree_index: np.ndarray             # (T,) int32 each tree's index in the whole forest (a tile's are a subset)

    @property
    def tree_count(self) -> int:
        return len(self.tree_template)

    def local_tree(self, forest_tree: np.ndarray) -> np.ndarray:
        """Each forest tree index (a ``*_tree`` value) as its position in this topology's trees:
        the same for a whole forest, a tile's or a subset's own order otherwise."""
        lookup = np.full(int(self.tree_index.max(initial=-1)) + 1, -1, np.int64)
        lookup[self.tree_index] = np.arange(self.tree_count)
        return lookup[forest_tree]

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class Frame:
    index: int
    leaf_positions: np.ndarray         # (Nl,3) float32 m, same order as Topology.leaf_rest_positions
    branch_positions: np.ndarray       # (Nb,3) float32 m
    stats: dict = field(default_factory=dict)
    voxel_positions: np.ndarray | None = None  # (P,3) float32 m, on request
    # With wind: the live wind particles (slot order) and where large sway acts.
    wind_positions: np.ndarray | None = None       # (W,3) float32 m
    wind_stage: np.ndarray | None = None           # (W,) int32, 1 = born on the path
    wind_speed: np.ndarray | None = None           # (W,) float32 m/s
    particle_wind_force: np.ndarray | None = None  # (P,) float32 |F_big| per voxel particle (m/s^2)


def vertex_wind(force, topology: Topology) -> tuple[np.ndarray, np.ndarray]:
    """(leaf, branch) |F_big| of each vertex's voxel particle (m/s^2) from a frame's
    ``particle_wind_force`` (None without a wind: zeros)."""
    if force is None:
        return np.zeros(len(topology.leaf_vertex_tree), np.float32), np.zeros(len(topology.branch_vertex_tree), np.float32)
    return force[topology.leaf_vertex_particle], force[topology.branch_vertex_particle]


def bark_uv(rest: np.ndarray, vertex_tree: np.ndarray, trees: int) -> np.ndarray:
    """(N,2) UVs of the bark: u the angle about the tree's vertical axis through the mean of its
    bark in x and z (about its trunk; 0..1), v the height in metres (bark textures tile along the trunk)."""
    lo = np.full((trees, 3), np.inf)
    np.minimum.at(lo, vertex_tree, rest)
    base = np.zeros((trees, 3))
    for k in (0, 2):
        base[:, k] = np.bincount(vertex_tree, rest[:, k], trees) / np.maximum(np.bincount(vertex_tree, None, trees), 1)
    r = rest - base[vertex_tree]
    u = (np.arctan2(r[:, 2], r[:, 0]) / (2 * np.pi)) % 1.0
    v = rest[:, 1] - lo[vertex_tree, 1]
    return np.column_stack([u, v]).astype(np.float32)
