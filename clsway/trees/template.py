"""TreeTemplate: one tree's static arrays, in the tree's own frame (metres, Y up, base at origin).

Every tree of a forest is a template plus a transform; templates never change during a run.
Leaves are stored generically (CSR over vertices, a flat spring list) so that generated grid
leaves and imported leaves of any topology go through the same kernels.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

SPRING_STRUCTURAL, SPRING_SHEAR, SPRING_BEND = 0, 1, 2


@dataclass
class TreeTemplate:
    name: str
    # Branches: generalized cylinders skinned to bones.
    branch_vertex_rest: np.ndarray     # (Vb,3) float32 m
    branch_triangles: np.ndarray       # (Tb,3) int32, indices into branch vertices
    branch_polygon_count: int          # faces as modelled (one ring quad = one polygon)
    branch_vertex_bones: np.ndarray    # (Vb,4) int32 bone indices (unused slots repeat slot 0)
    branch_vertex_weights: np.ndarray  # (Vb,4) float32 skin weights, rows sum to 1
    # Bones: one per branch segment, parents before children, bone 0 = trunk base.
    bone_head: np.ndarray              # (B,3) float32 m, rest
    bone_tail: np.ndarray              # (B,3) float32 m, rest; the tail is the end effector
    bone_parent: np.ndarray            # (B,) int32, -1 for the root
    # Leaves: mass-spring meshes.
    leaf_vertex_rest: np.ndarray       # (Vl,3) float32 m
    leaf_vertex_start: np.ndarray      # (L+1,) int32 CSR: leaf l owns vertices [start[l], start[l+1])
    leaf_vertex_weight: np.ndarray     # (Vl,) float32 1 at the petiole row, falling linearly to 0 at the tip
    leaf_vertex_petiole: np.ndarray    # (Vl,) uint8 1 for the petiole row (tied to the twig)
    leaf_triangles: np.ndarray         # (Tl,3) int32, indices into leaf vertices
    leaf_polygon_count: int            # faces as modelled (one grid cell = one polygon)
    leaf_bone: np.ndarray              # (L,) int32 bone of the twig each leaf grows on
    spring_pair: np.ndarray            # (S,2) int32 leaf vertex indices i, j
    spring_weight: np.ndarray          # (S,) float32 mean of the endpoints' weights: k = k_tip + (k_petiole-k_tip)*w
    spring_kind: np.ndarray            # (S,) int8 SPRING_STRUCTURAL | SPRING_SHEAR | SPRING_BEND

    @property
    def leaf_count(self) -> int:
        return len(self.leaf_vertex_start) - 1

    @property
    def leaf_vertex_leaf(self) -> np.ndarray:
        """(Vl,) int32 leaf of each leaf vertex (derived from the CSR)."""
        return np.repeat(np.arange(self.leaf_count, dtype=np.int32), np.diff(self.leaf_vertex_start))

    @property
    def bone_count(self) -> int:
        return len(self.bone_parent)

    @property
    def leaf_length_median(self) -> float:
        """Median petiole-to-tip extent of the leaves (m): the default voxel edge."""
        starts, ends = self.leaf_vertex_start[:-1], self.leaf_vertex_start[1:]
        lengths = []
        for a, b in zip(starts, ends):
            p = self.leaf_vertex_rest[a:b].astype(np.float64)
            petiole = self.leaf_vertex_petiole[a:b].astype(bool)
            base = p[petiole].mean(axis=0) if petiole.any() else p[0]
            lengths.append(np.linalg.norm(p - base, axis=1).max())
        return float(np.median(lengths)) if lengths else 0.0

    def counts(self) -> dict:
        return {
            "branch_polygons": int(self.branch_polygon_count),
            "branch_vertices": int(len(self.branch_vertex_rest)),
            "branch_triangles": int(len(self.branch_triangles)),
            "bones": int(self.bone_count),
            "leaves": int(self.leaf_count),
            "leaf_polygons": int(self.leaf_polygon_count),
            "leaf_vertices": int(len(self.leaf_vertex_rest)),
            "leaf_springs": int(len(self.spring_pair)),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray)}

    def check(self) -> None:
        """Invariants every template must keep; raises ValueError naming the broken one."""
        B = self.bone_count
        problems = []
        if B == 0:
            problems.append("no bones")
        if B and self.bone_parent[0] != -1:
            problems.append("bone 0 is not the root")
        if B and np.any(self.bone_parent[1:] >= np.arange(1, B)):
            problems.append("a bone's parent comes after it")
        if len(self.branch_vertex_rest) and (self.branch_vertex_bones.min() < 0 or self.branch_vertex_bones.max() >= B):
            problems.append("skin bone index out of range")
        if len(self.branch_vertex_weights) and not np.allclose(self.branch_vertex_weights.sum(1), 1, atol=1e-5):
            problems.append("skin weights do not sum to 1")
        if self.leaf_count and (self.leaf_bone.min() < 0 or self.leaf_bone.max() >= B):
            problems.append("leaf bone out of range")
        if len(self.spring_pair) and (self.spring_pair.min() < 0 or self.spring_pair.max() >= len(self.leaf_vertex_rest)):
            problems.append("spring vertex out of range")
        if problems:
            raise ValueError(f"tree template {self.name!r}: " + "; ".join(problems))


def grid_leaf_topology(nu: int, nv: int):
    """Springs, triangles and vertex weights of one ``nu x nv`` leaf grid, vertex = j*nu + i
    with row j = 0 at the petiole.

    Returns (pairs (S,2), kinds (S,), triangles (T,3), weights (nu*nv,)): structural springs
    along u and v, shear springs on both cell diagonals, bend springs two apart along u and v;
    a vertex's weight falls linearly from 1 (petiole row) to 0 (tip row).
    """
    def vid(i, j):
        return j * nu + i

    pairs, kinds = [], []
    for j in range(nv):
        for i in range(nu):
            if i + 1 < nu:
                pairs.append((vid(i, j), vid(i + 1, j))); kinds.append(SPRING_STRUCTURAL)
            if j + 1 < nv:
                pairs.append((vid(i, j), vid(i, j + 1))); kinds.append(SPRING_STRUCTURAL)
            if i + 1 < nu and j + 1 < nv:
                pairs.append((vid(i, j), vid(i + 1, j + 1))); kinds.append(SPRING_SHEAR)
                pairs.append((vid(i + 1, j), vid(i, j + 1))); kinds.append(SPRING_SHEAR)
            if i + 2 < nu:
                pairs.append((vid(i, j), vid(i + 2, j))); kinds.append(SPRING_BEND)
            if j + 2 < nv:
                pairs.append((vid(i, j), vid(i, j + 2))); kinds.append(SPRING_BEND)
    tris = []
    for j in range(nv - 1):
        for i in range(nu - 1):
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i, j + 1), vid(i + 1, j + 1)
            tris += [(a, b, d), (a, d, c)]
    weights = np.repeat(1.0 - np.arange(nv) / (nv - 1), nu)
    return np.array(pairs, np.int32), np.array(kinds, np.int8), np.array(tris, np.int32), weights


def concat(parts: list[np.ndarray], dtype, width: int | None = None) -> np.ndarray:
    if not parts:
        return np.zeros((0, width) if width else (0,), dtype)
    return np.ascontiguousarray(np.concatenate(parts), dtype=dtype)
