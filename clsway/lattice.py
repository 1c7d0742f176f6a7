"""Voxel lattices (paper section 2.2): a box around each tree template, cut into leaf-sized voxels, with a
voxel particle at every corner of the voxels that hold geometry plus a shell around them.

A lattice is built once per template, in the template's frame, and shared by every tree of that
template: a tree scaled by s has voxels of edge s*h, and its R distances scale by s.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .constants import LATTICE_BLOCK_GATHER, NEIGHBOR_COUNT
from .trees import TreeTemplate

# The 26 neighbours: 6 face, 12 edge, 8 body-diagonal, in this fixed order.
NEIGHBOR_OFFSETS = np.array(sorted((o for o in itertools.product((-1, 0, 1), repeat=3) if any(o)),
                                   key=lambda o: (sum(map(abs, o)), o)), np.int32)
assert len(NEIGHBOR_OFFSETS) == NEIGHBOR_COUNT
NEIGHBOR_REST = np.sqrt((NEIGHBOR_OFFSETS ** 2).sum(1)).astype(np.float32)  # in units of h


@dataclass
class Lattice:
    h: float                         # voxel edge (m, template frame)
    origin: np.ndarray               # (3,) float32 m, position of corner (0,0,0)
    dims: tuple[int, int, int]       # voxels of the box along x, y, z
    voxel_count: int                 # occupied voxels plus shell
    particle_ijk: np.ndarray         # (P,3) int32 corner index in the box
    particle_key: np.ndarray         # (P,) uint32 corner index independent of shell and sparsity (noise key)
    particle_rest: np.ndarray        # (P,3) float32 m, rest position
    particle_neighbors: np.ndarray   # (P,26) int32 particle index per NEIGHBOR_OFFSETS, -1 where absent
    particle_pinned: np.ndarray      # (P,) uint8 1 for the bottom layer (the trunk base)
    leaf_vertex_particle: np.ndarray  # (Vl,) int32 nearest corner of the voxel holding the vertex
    leaf_vertex_R: np.ndarray         # (Vl,) float32 m, rest distance to that particle
    bone_tip_particle: np.ndarray     # (B,) int32 likewise for each bone tip (end effector)
    bone_tip_R: np.ndarray            # (B,) float32 m

    @property
    def particle_count(self) -> int:
        return len(self.particle_ijk)

    def stats(self) -> dict:
        nx, ny, nz = self.dims
        return {"h": self.h, "dims": list(self.dims), "dense_voxels": nx * ny * nz, "voxels": self.voxel_count,
                "particles": self.particle_count, "dense_particles": (nx + 1) * (ny + 1) * (nz + 1)}


def _bone_samples(template: TreeTemplate, h: float) -> np.ndarray:
    """Points along every bone, at most h/2 apart, so that the lattice follows each branch."""
    head = template.bone_head.astype(np.float64)
    tail = template.bone_tail.astype(np.float64)
    n = np.maximum(np.ceil(np.linalg.norm(tail - head, axis=1) / (0.5 * h)).astype(int), 1)
    bone = np.repeat(np.arange(len(n)), n + 1)
    t = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
    return head[bone] + (tail - head)[bone] * t[:, None]


MAX_BOX_CORNERS = 1 << 27  # the dense box is indexed once at build time (int32): 0.5 GB at most


class LatticeError(ValueError):
    """A lattice that cannot be built: a voxel size of zero, or more voxels than the noise key can number."""


def corner_key(ijk_geo: np.ndarray) -> np.ndarray:
    """Pack corner indices relative to the geometry's box (x, z in [-1024, 1023], y in [0, 1023])
    into one uint32: the noise key of a corner, the same however the lattice is thinned."""
    x, y, z = (ijk_geo[:, k].astype(np.int64) for k in range(3))
    if len(x) and (x.min() < -1024 or x.max() > 1023 or z.min() < -1024 or z.max() > 1023 or y.min() < 0 or y.max() > 1023):
        raise LatticeError("the lattice is too large for the noise key: at most 2048 x 1024 x 2048 voxels "
                              "(x, y, z); raise lattice.voxel_size")
    return (((x + 1024) << 21) | ((z + 1024) << 10) | y).astype(np.uint32)


def neighbor_table(ijk: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(N,26) int32: for each of the N cells at ``ijk`` (inside the dense grid ``index``), the
    number that ``index`` holds at each NEIGHBOR_OFFSETS neighbour (-1 outside the grid or where
    ``index`` is -1). The grid is padded by one cell of -1, so that every neighbour is one flat
    offset away (30-40x faster than bounds checks per neighbour; a transient copy of the grid)."""
    shape = np.array(index.shape, np.int64)
    padded = np.full(tuple(shape + 2), -1, np.int32)
    padded[1:-1, 1:-1, 1:-1] = index
    strides = np.array([(shape[1] + 2) * (shape[2] + 2), shape[2] + 2, 1], np.int64)
    flat = (np.asarray(ijk, np.int64) + 1) @ strides
    return padded.ravel()[flat[:, None] + NEIGHBOR_OFFSETS.astype(np.int64) @ strides]


def block_table(neighbors: np.ndarray, lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """The neighbour table (P,26) by blocks of ``lanes`` consecutive particles (the last block
    partial): first (B,26) int32, the neighbour index of lane 0 where every present lane's is
    first + lane (LATTICE_BLOCK_GATHER where not, or where first .. first + lanes - 1 leaves the lattice),
    and present (B,26) uint16, bit e set where lane e has that neighbour."""
    if not 0 < lanes <= 16:
        raise ValueError(f"lanes must be 1..16 (the lane mask is a uint16), got {lanes}")
    P = len(neighbors)
    blocks = -(-P // lanes)
    padded = -np.ones((blocks * lanes, neighbors.shape[1]), np.int64)
    padded[:P] = neighbors
    nb = padded.reshape(blocks, lanes, -1)
    lane = np.arange(lanes)[None, :, None]
    present = nb >= 0
    start = np.where(present, nb - lane, np.iinfo(np.int64).min)
    first = start.max(axis=1)
    low = np.where(present, nb - lane, np.iinfo(np.int64).max).min(axis=1)
    runs_on = (first == low) & (first >= 0) & (first + lanes <= P)
    mask = (present.astype(np.int64) << lane).sum(axis=1)
    return np.where(runs_on, first, LATTICE_BLOCK_GATHER).astype(np.int32), mask.astype(np.uint16)


def _box_dilate(grid: np.ndarray, r: int) -> np.ndarray:
    """Dilation by a (2r+1)^3 cube, separably: a window count along each axis (cumulative sums)."""
    out = grid
    for axis in range(3):
        c = np.cumsum(out, axis=axis, dtype=np.int32)
        c = np.concatenate([np.zeros_like(np.take(c, [0], axis=axis)), c], axis=axis)
        n = out.shape[axis]
        hi = np.clip(np.arange(n) + r + 1, 0, n)
        lo = np.clip(np.arange(n) - r, 0, n)
        out = (np.take(c, hi, axis=axis) - np.take(c, lo, axis=axis)) > 0
    return out


def _close(occupied: np.ndarray, r: int) -> np.ndarray:
    """Morphological closing by a cube of radius r: the crown as a solid, gaps up to 2r filled.
    Padded so that the erosion does not eat in from the box's faces."""
    padded = np.pad(occupied, r)
    closed = ~_box_dilate(~_box_dilate(padded, r), r)
    return occupied | closed[r:-r, r:-r, r:-r]


def build_lattice(template: TreeTemplate, voxel_size: float | None = None, shell: int = 1, fill: int = 0,
                  level: int = 0) -> Lattice:
    """``fill``: radius (voxels) of the closing that makes the crown solid (0: geometry only).
    ``level``: a level of detail (clsway.lod) whose ``voxel_size`` is 2^level times the full
    resolution's: its corners are every 2^level-th corner of the full-resolution lattice (both
    boxes start at the geometry's lowest corner), and each takes that corner's noise key, so
    that a tree's noise is the same signal at every level."""
    h = float(voxel_size or template.leaf_length_median)
    if not h > 0:
        raise LatticeError(f"tree template {template.name!r}: voxel size must be > 0, got {h}")
    registered = np.concatenate([template.leaf_vertex_rest, template.bone_tail]).astype(np.float64)
    occupying = np.concatenate([registered, _bone_samples(template, h)])
    lo = occupying.min(0)
    hi = occupying.max(0)
    # The box stands on the trunk base (no shell below it: that layer is pinned).
    origin = np.array([lo[0] - shell * h, lo[1], lo[2] - shell * h])
    dims = np.floor((hi - origin) / h).astype(np.int64) + 1 + np.array([shell, shell, shell])
    corners = int(np.prod(dims + 1))
    if corners > MAX_BOX_CORNERS or np.any(dims + 1 > [2048, 1024, 2048]):
        raise LatticeError(f"tree template {template.name!r}: its box would be {' x '.join(map(str, dims))} voxels of "
                           f"{h:.4g} m ({corners:,} corners; at most {MAX_BOX_CORNERS:,} and 2048 x 1024 x 2048, which "
                           "the noise key can number); raise lattice.voxel_size")
    voxels = np.clip(np.floor((occupying - origin) / h).astype(np.int64), 0, dims - 1)
    occupied = np.zeros(dims, bool)
    occupied[tuple(voxels.T)] = True
    if fill:
        occupied = _close(occupied, int(fill))
    if shell:
        occupied = _box_dilate(occupied, shell)  # `shell` rings of 26-neighbours = a cube of radius shell
    corner = np.zeros(dims + 1, bool)
    for o in itertools.product((0, 1), repeat=3):
        corner[o[0]:o[0] + dims[0], o[1]:o[1] + dims[1], o[2]:o[2] + dims[2]] |= occupied
    particle_ijk = np.argwhere(corner).astype(np.int32)  # C order: deterministic
    index = -np.ones(dims + 1, np.int32)
    index[tuple(particle_ijk.T)] = np.arange(len(particle_ijk), dtype=np.int32)

    neighbors = neighbor_table(particle_ijk, index)

    def register(points):
        local = (points - origin) / h
        voxel = np.clip(np.floor(local).astype(np.int64), 0, dims - 1)
        nearest = np.clip(np.rint(local).astype(np.int64), voxel, voxel + 1)
        particle = index[tuple(nearest.T)]
        if np.any(particle < 0):
            raise AssertionError("a registered point's voxel has no particle")  # construction guarantees it
        R = np.linalg.norm(points - (origin + nearest * h), axis=1)
        return particle.astype(np.int32), R.astype(np.float32)

    leaf_p, leaf_R = register(template.leaf_vertex_rest.astype(np.float64))
    tip_p, tip_R = register(template.bone_tail.astype(np.float64))
    return Lattice(
        h=h, origin=origin.astype(np.float32), dims=tuple(int(d) for d in dims), voxel_count=int(occupied.sum()),
        particle_ijk=particle_ijk, particle_key=corner_key((particle_ijk - np.array([shell, 0, shell])) << level),
        particle_rest=(origin + particle_ijk * h).astype(np.float32),
        particle_neighbors=neighbors, particle_pinned=(particle_ijk[:, 1] == 0).astype(np.uint8),
        leaf_vertex_particle=leaf_p, leaf_vertex_R=leaf_R, bone_tip_particle=tip_p, bone_tip_R=tip_R,
    )


def box_lattice(nx: int, ny: int, nz: int, h: float = 1.0) -> Lattice:
    """A dense box of nx x ny x nz voxels, no geometry registered: for analytic tests and plots."""
    ijk = np.argwhere(np.ones((nx + 1, ny + 1, nz + 1), bool)).astype(np.int32)
    index = -np.ones((nx + 1, ny + 1, nz + 1), np.int32)
    index[tuple(ijk.T)] = np.arange(len(ijk), dtype=np.int32)
    empty_i, empty_f = np.zeros(0, np.int32), np.zeros(0, np.float32)
    return Lattice(h=float(h), origin=np.zeros(3, np.float32), dims=(nx, ny, nz), voxel_count=nx * ny * nz,
                   particle_ijk=ijk, particle_key=corner_key(ijk), particle_rest=(ijk * h).astype(np.float32),
                   particle_neighbors=neighbor_table(ijk, index),
                   particle_pinned=(ijk[:, 1] == 0).astype(np.uint8),
                   leaf_vertex_particle=empty_i, leaf_vertex_R=empty_f, bone_tip_particle=empty_i, bone_tip_R=empty_f)


def gust_grid(lattice: Lattice, spacing: float, box: Lattice | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Trilinear weights of every particle on a coarse grid of gust nodes ``spacing`` apart
    (template frame) over the lattice's box (or ``box``'s: a coarser level of detail reads the
    full-resolution lattice's grid): node (P,8) int32, weight (P,8) float32, node count."""
    box = lattice if box is None else box
    extent = np.array(box.dims, np.float64) * box.h
    g = np.floor(extent / spacing).astype(np.int64) + 2
    local = (lattice.particle_rest.astype(np.float64) - box.origin) / spacing
    cell = np.clip(np.floor(local).astype(np.int64), 0, g - 2)
    frac = np.clip(local - cell, 0.0, 1.0)
    nodes, weights = [], []
    for dx, dy, dz in itertools.product((0, 1), repeat=3):
        c = cell + (dx, dy, dz)
        nodes.append((c[:, 0] * g[1] + c[:, 1]) * g[2] + c[:, 2])
        w = (frac[:, 0] if dx else 1 - frac[:, 0]) * (frac[:, 1] if dy else 1 - frac[:, 1]) * (frac[:, 2] if dz else 1 - frac[:, 2])
        weights.append(w)
    return np.stack(nodes, 1).astype(np.int32), np.stack(weights, 1).astype(np.float32), int(np.prod(g))
