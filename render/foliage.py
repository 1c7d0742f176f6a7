"""Render-time foliage: each simulated leaf is drawn as ``copies`` leaves, the leaf
itself and copies turned about its petiole and spread around it, all carried by the simulated
leaf's own frame every frame (so they flutter and sway with it). The paper's leaf count (2,884
leaves of 12 cm on a 12 m tree) renders as a bare early-spring crown; a summer crown needs
several times the leaf area, and the simulation need not pay for it: the copies, and every drawn
leaf grown about its petiole by ``size`` (``render.leaf_size``, ``conifer_leaf_size``), give it.

Leaves of the generated species are 3 x 4 grids (three vertices across, four rows from the
petiole to the tip) whose outline is a blunt hexagon; the renderer draws them with a narrow
base and a pointed tip (``OUTLINE``: each row's side vertices pulled towards its midrib vertex),
a cut-out by geometry, so every pass (beauty, AOVs, IDs) sees the same leaf at no cost.

Level of detail by distance (``LeafLod``): where a leaf's image is small, its copies shrink to
nothing, the last copy first (each over an octave of the leaf's size in pixels), and the leaves
that remain grow so that the leaf area of every leaf's group stays what it was (the crown keeps
its density, so a tree does not thin out as it recedes). A copy shrunk to nothing is written as
NaN: Embree leaves such triangles out of the BVH it rebuilds every frame (measured: half the
triangles NaN, 0.42 of the build time), while the mesh keeps every triangle, so the topology,
the USD and the motion vectors never change. Everything varies smoothly with the distance: no
leaf appears or vanishes at a visible size.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clsway.cache import RECENT_FRAMES


def _rotations(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues: (n,3) axis * angle -> (n,3,3)."""
    theta = np.linalg.norm(axis_angle, axis=1)
    k = axis_angle / np.maximum(theta, 1e-12)[:, None]
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


GRID_ACROSS, GRID_ROWS = 3, 4
OUTLINE = np.array([0.5, 1.0, 0.8, 0.0])  # per row, petiole first: share of the leaf's width kept


@dataclass
class LeafLod:
    """Per frame: the camera (m) and its focal length in pixels; copies start to fade where a
    leaf is ``pixels`` long on screen (the last copy at twice that)."""
    position: np.ndarray
    focal_px: float
    pixels: float


class Foliage:
    """Built once from the topology; ``positions(leaf_positions)`` per frame."""

    def __init__(self, topology, copies: int, spread: float, seed: int = 0, size=1.0, backend=None):
        """``size``: of the drawn leaves against the simulated ones, one value or one per leaf;
        ``backend``: where each frame is placed (kernels/foliage.cl; default placement_backend())."""
        self.copies = int(copies)
        self.backend = backend
        leaf = topology.leaf_vertex_leaf.astype(np.int64)
        rest = topology.leaf_rest_positions.astype(np.float64)
        self.vertex_count = len(rest)
        self.leaf = leaf
        L = int(leaf.max()) + 1 if len(leaf) else 0
        self.leaf_count = L
        self.size = np.broadcast_to(np.asarray(size, np.float64), (L,))
        petiole = topology.leaf_vertex_petiole.astype(bool)
        weight = np.where(petiole, 1.0, 0.0)
        count = np.maximum(np.bincount(leaf, weight, L), 1)
        self._petiole_weight = weight / count[leaf]
        anchor = self._anchor(rest)
        # fixed per leaf: the rest tip (farthest vertex from the anchor) and side (farthest from that line)
        d = np.linalg.norm(rest - anchor[leaf], axis=1)
        self.tip = _argmax_per(leaf, d, L)
        t = rest[self.tip][leaf] - anchor[leaf]
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        r = rest - anchor[leaf]
        side = np.linalg.norm(r - (r * t).sum(1, keepdims=True) * t, axis=1)
        self.side = _argmax_per(leaf, side, L)
        self._outline = self._grid_outline(leaf, petiole, L)
        self._rest = topology.leaf_rest_positions
        self._recent = {}
        self._placement = None
        self.leaf_length = self.size * np.maximum(d[self.tip], 1e-6)  # anchor to tip as drawn, m
        rng = np.random.default_rng(seed)
        K = self.copies - 1
        # copy k of a leaf: turned by up to ~70 degrees, mostly about the leaf's normal, and moved
        # by up to `spread` in the leaf's frame (less along its normal: copies stay in the crown's shell)
        axis = rng.normal(0, 1, (K, L, 3)) * np.array([0.35, 0.35, 1.0])
        angle = rng.uniform(0.5, 1.2, (K, L, 1)) * rng.choice([-1, 1], (K, L, 1))
        self.turn = _rotations((axis / np.linalg.norm(axis, axis=2, keepdims=True) * angle).reshape(-1, 3)).reshape(K, L, 3, 3)
        self.offset = rng.uniform(-1, 1, (K, L, 3)) * np.array([1.0, 1.0, 0.4]) * spread
        self.scale = rng.uniform(0.8, 1.15, (K, L, 1, 1))

    @classmethod
    def for_scene(cls, scene, topology, backend=None) -> "Foliage":
        """The rendered leaves the scene's render keys ask for (the renderer's and the USD's)."""
        spec = scene.render
        size = by_preset(scene, topology, spec.conifer_leaf_size, spec.leaf_size)[leaf_trees(topology)]
        return cls(topology, spec.leaf_copies, spec.leaf_spread, seed=scene.scene.seed, size=size, backend=backend)

    def facing_down(self, leaf_triangles: np.ndarray) -> np.ndarray:
        """(L,) bool: the leaves whose triangles, as modelled, face the ground at rest (their
        area-weighted normal points down): :meth:`triangles` turns them over, so that every leaf's
        front (its upper side, the darker one) faces the sky."""
        tris = np.asarray(leaf_triangles, np.int64)
        if not len(tris):
            return np.zeros(self.leaf_count, bool)
        rest = np.asarray(self._rest, np.float64)
        a, b, c = rest[tris[:, 0]], rest[tris[:, 1]], rest[tris[:, 2]]
        up = np.cross(b - a, c - a)[:, 1]
        return np.bincount(self.leaf[tris[:, 0]], up, self.leaf_count) < 0

    @staticmethod
    def _grid_outline(leaf, petiole, L):
        """(side vertex indices, their midrib vertex, the width they keep) when every leaf is a
        generated 3 x 4 grid, else None (OBJ leaves keep the outline they were modelled with)."""
        per = GRID_ACROSS * GRID_ROWS
        if L == 0 or len(leaf) != per * L or not np.array_equal(leaf, np.repeat(np.arange(L), per)):
            return None
        local = np.tile(np.arange(per), L)
        if not np.array_equal(petiole, local < GRID_ACROSS):
            return None
        row, col = local // GRID_ACROSS, local % GRID_ACROSS
        side = np.nonzero(col != GRID_ACROSS // 2)[0]
        mid = side - col[side] + GRID_ACROSS // 2
        return side, mid, OUTLINE[row[side]][:, None]

    def _anchor(self, positions):
        return np.stack([np.bincount(self.leaf, positions[:, k] * self._petiole_weight, self.leaf_count)
                         for k in range(3)], 1)

    def triangles(self, leaf_triangles: np.ndarray) -> np.ndarray:
        """(copies * T, 3) triangles over the copies' vertices (copy k's vertices follow copy k-1's),
        each leaf's wound so that its front faces the sky at rest (the copies turn mostly about the
        leaf's normal, so they keep its side up)."""
        t = np.asarray(leaf_triangles, np.int64)
        if len(t):
            flip = self.facing_down(t)[self.leaf[t[:, 0]]]
            t = np.where(flip[:, None], t[:, [0, 2, 1]], t)
        return np.concatenate([t + k * self.vertex_count for k in range(self.copies)]).astype(np.int32)

    def rendered_leaf(self) -> np.ndarray:
        """(copies * N,) int64: per rendered vertex, its rendered leaf (copy k of leaf l: k * leaf_count + l)."""
        return np.concatenate([self.leaf + k * self.leaf_count for k in range(self.copies)])

    def replicate(self, per_vertex: np.ndarray) -> np.ndarray:
        """A per-vertex attribute repeated for every copy."""
        return np.concatenate([per_vertex] * self.copies)

    def placed(self, index: int, leaf_positions: np.ndarray, lod: LeafLod | None = None) -> np.ndarray:
        """``positions`` of cached frame ``index`` at its own camera's ``lod``, kept for the last
        RECENT_FRAMES placements: with motion vectors each frame is drawn beside both neighbours,
        so a frame placed once serves as its own positions and as its neighbours' next and
        previous. Treat it as read-only: the renderer hands it to Mitsuba without a copy."""
        key = (int(index), None if lod is None else (tuple(np.asarray(lod.position, float)), float(lod.focal_px), float(lod.pixels)))
        if key not in self._recent:
            self._recent[key] = self.positions(leaf_positions, lod)
            while len(self._recent) > RECENT_FRAMES:
                del self._recent[next(iter(self._recent))]  # the oldest placed
        return self._recent[key]

    def placement(self):
        """The per-leaf constants on the backend (kernels/foliage.cl), uploaded on first use."""
        if self._placement is None:
            from clsway.stages.foliage import Placement
            N, L, K = self.vertex_count, self.leaf_count, self.copies - 1
            order = np.argsort(self.leaf, kind="stable")
            mid, keep = np.arange(N), np.ones(N)
            if self._outline is not None:
                side, mid[side], keep[side] = self._outline[0], self._outline[1], self._outline[2][:, 0]
            self._placement = Placement(self.backend or placement_backend(), self.copies, {
                "foliage_leaf_start": np.searchsorted(self.leaf[order], np.arange(L + 1)),
                "foliage_vertex_order": order, "foliage_vertex_mid": mid, "foliage_vertex_keep": keep,
                "foliage_vertex_weight": self._petiole_weight, "foliage_leaf_tip": self.tip, "foliage_leaf_side": self.side,
                "foliage_leaf_size": self.size, "foliage_leaf_length": self.leaf_length,
                "foliage_copy_turn": (self.scale * self.turn).reshape(K, L, 9), "foliage_copy_offset": self.offset,
                "foliage_copy_area": self.scale[:, :, 0, 0] ** 2})
        return self._placement

    def positions(self, leaf_positions: np.ndarray, lod: LeafLod | None = None) -> np.ndarray:
        """(copies * N, 3) float32 positions of the rendered leaves for one frame; with ``lod``,
        copies shrink with distance (NaN where gone) and the rest grow to keep the leaf area."""
        from clsway.stages.foliage import foliage_place
        out = np.empty((self.copies * self.vertex_count, 3), np.float32)
        if lod is None:
            foliage_place(self.placement(), leaf_positions, out)
        else:
            foliage_place(self.placement(), leaf_positions, out, np.asarray(lod.position, np.float64), lod.focal_px,
                          lod.pixels)
        return out


def placement_backend():
    """The OpenCL device where one works, else the kernel's NumPy twin: the paper forest's 30 M
    rendered vertices placed in 0.56 s by the kernel on 2 cores, 4.8 s by the twin (2.3 s by the
    float64 NumPy placement this replaced)."""
    from clsway.errors import DeviceError
    from clsway.runtime import get_backend
    try:
        return get_backend()
    except DeviceError:
        from clsway.backend import NumpyBackend
        return NumpyBackend()


def by_preset(scene, topology, conifer, other) -> np.ndarray:
    """Per tree, ``conifer`` where its template is of the `conifer` preset, else ``other``."""
    from clsway.forest import template_presets
    values = np.array([conifer if p == "conifer" else other for p in template_presets(scene)], np.float64)
    return values[topology.tree_template.astype(np.int64)]


def leaf_trees(topology) -> np.ndarray:
    """(L,) int64 the tree of each simulated leaf."""
    leaf = topology.leaf_vertex_leaf.astype(np.int64)
    tree = np.zeros(int(leaf.max()) + 1 if len(leaf) else 0, np.int64)
    tree[leaf] = topology.leaf_vertex_tree
    return tree


def _argmax_per(group: np.ndarray, value: np.ndarray, groups: int) -> np.ndarray:
    """Index of the largest value within each group (of ties, the last), every group non-empty:
    one pass over the vertices sorted by group (the topology's are already), where a lexsort by
    value took 7.7 s of the paper forest's 14 s foliage build."""
    order = np.arange(len(group)) if np.all(group[1:] >= group[:-1]) else np.argsort(group, kind="stable")
    g, v = group[order], value[order]
    start = np.searchsorted(g, np.arange(groups))
    if groups and (start[-1] >= len(g) or np.any(g[start] != np.arange(groups))):
        raise ValueError("leaves without vertices: every leaf index up to the largest needs its vertices")
    best = np.maximum.reduceat(v, start) if groups else v[:0]
    hits = np.flatnonzero(v == best[g])
    last = hits[np.r_[g[hits][1:] != g[hits][:-1], True]] if len(hits) else hits
    return order[last]
