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


def _frame(a, b, c):
    """Orthonormal frames (n,3,3), columns tip t, width w, normal n, from anchor a, tip b, side c."""
    t = b - a
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.cross(t, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    w = np.cross(n, t)
    return np.stack([t, w, n], axis=2)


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

    def __init__(self, topology, copies: int, spread: float, seed: int = 0, size=1.0):
        """``size``: of the drawn leaves against the simulated ones, one value or one per leaf."""
        self.copies = int(copies)
        leaf = topology.leaf_vertex_leaf.astype(np.int64)
        rest = topology.leaf_rest_positions.astype(np.float64)
        self.vertex_count = len(rest)
        self.leaf = leaf
        L = int(leaf.max()) + 1 if len(leaf) else 0
        self.leaf_count = L
        self.size = np.broadcast_to(np.asarray(size, np.float64), (L,))
        per = len(leaf) // L if L else 0
        self._per = per if per and len(leaf) == per * L and np.array_equal(leaf, np.repeat(np.arange(L), per)) else 0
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
        self.leaf_length = self.size * np.maximum(_max_per(leaf, d, L), 1e-6)  # anchor to tip as drawn, m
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
    def for_scene(cls, scene, topology) -> "Foliage":
        """The rendered leaves the scene's render keys ask for (the renderer's and the USD's)."""
        spec = scene.render
        size = by_preset(scene, topology, spec.conifer_leaf_size, spec.leaf_size)[leaf_trees(topology)]
        return cls(topology, spec.leaf_copies, spec.leaf_spread, seed=scene.scene.seed, size=size)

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

    def outlined(self, leaf_positions: np.ndarray) -> np.ndarray:
        """The simulated leaves as drawn: grid leaves narrowed at the base and pointed at the tip."""
        v = np.array(leaf_positions, np.float64)
        if self._outline is not None:
            side, mid, keep = self._outline
            v[side] = v[mid] + keep * (v[side] - v[mid])
        return v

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

    def lod_factors(self, anchor: np.ndarray, lod: LeafLod | None) -> tuple[np.ndarray, np.ndarray]:
        """(K, L) size of each copy (1 whole, 0 gone) and (L,) growth of every leaf that remains,
        so that sum over the group of (copy scale x size x growth)^2 keeps its value without LOD."""
        K, L = self.copies - 1, self.leaf_count
        if lod is None or K == 0:
            return np.ones((K, L)), np.ones(L)
        distance = np.maximum(np.linalg.norm(anchor - np.asarray(lod.position, np.float64), axis=1), 1e-6)
        pixels = self.leaf_length * float(lod.focal_px) / distance
        # copy k (1..K) fades from start_k down to start_k / 2 pixels; the last copy starts at 2x
        start = float(lod.pixels) * (1.0 + np.arange(1, K + 1) / K)[:, None]
        t = np.clip(np.log2(pixels[None, :] / (start / 2)), 0.0, 1.0)
        size = t * t * (3 - 2 * t)
        scale2 = self.scale[:, :, 0, 0] ** 2
        full = 1.0 + scale2.sum(0)
        kept = 1.0 + (scale2 * size ** 2).sum(0)
        return size, np.sqrt(full / kept)

    def positions(self, leaf_positions: np.ndarray, lod: LeafLod | None = None) -> np.ndarray:
        """(copies * N, 3) float32 positions of the rendered leaves for one frame; with ``lod``,
        copies shrink with distance (NaN where gone) and the rest grow to keep the leaf area."""
        simulated = leaf_positions.astype(np.float64)
        v = self._by_leaf(self.outlined(simulated))
        a = self._anchor(simulated)
        size, grow = self.lod_factors(a, lod)
        out = np.empty((self.copies,) + v.shape, np.float32)
        anchor = self._per_vertex(a)
        arm = v - anchor                                              # petiole to vertex
        out[0] = v if lod is None and np.all(self.size == 1.0) else anchor + self._per_vertex(self.size * grow)[..., None] * arm
        if self.copies > 1:
            F = _frame(a, simulated[self.tip], simulated[self.side])   # (L,3,3) leaf frame this frame
            local = self._apply(F.transpose(0, 2, 1), arm)            # vertices in their leaf's frame
        for k in range(self.copies - 1):
            M = F @ (self.scale[k] * (self.size * size[k] * grow)[:, None, None] * self.turn[k])  # (L,3,3)
            moved = self._apply(M, local)
            moved += self._per_vertex(a + np.einsum("lij,lj->li", F, self.offset[k]))
            if lod is not None:
                moved = np.where((self._per_vertex(size[k]) == 0)[..., None], np.nan, moved)  # gone: out of the BVH
            out[k + 1] = moved
        return out.reshape(-1, 3)

    def _by_leaf(self, per_vertex: np.ndarray) -> np.ndarray:
        """Vertices laid out as (L, per, 3) when every leaf has the same vertex count in order (the
        generated grids), so per-leaf values broadcast instead of being gathered 12 times over; else (N, 3)."""
        return per_vertex.reshape(self.leaf_count, self._per, 3) if self._per else per_vertex

    def _per_vertex(self, per_leaf: np.ndarray) -> np.ndarray:
        """A per-leaf array against ``_by_leaf``'s vertices: broadcast or gathered."""
        return per_leaf[:, None] if self._per else per_leaf[self.leaf]

    def _apply(self, M: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Each leaf's (L,3,3) matrix times its vertices (``_by_leaf``'s layout): one batched
        matmul over the leaves (at the paper's 577 k leaves 0.2 s, the per-vertex einsum 0.9 s)."""
        return x @ M.transpose(0, 2, 1) if self._per else np.einsum("lij,lj->li", M[self.leaf], x)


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


def _max_per(group: np.ndarray, value: np.ndarray, groups: int) -> np.ndarray:
    out = np.zeros(groups)
    np.maximum.at(out, group, value)
    return out


def _argmax_per(group: np.ndarray, value: np.ndarray, groups: int) -> np.ndarray:
    """Index of the largest value within each group."""
    order = np.lexsort((value, group))
    last = np.searchsorted(group[order], np.arange(groups), side="right") - 1
    return order[last]
