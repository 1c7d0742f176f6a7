"""Reference for kernels/collide.cl. The gather is brute force over every (voxel particle, wind
particle) pair, O(P N), so that it checks the binning as well as the sum."""
from __future__ import annotations

import numpy as np

from ..wind import BLOCK_SHIFT, FORCE_QUANTUM

QUANTUM = np.float32(FORCE_QUANTUM)
f32 = np.float32


def cell_of(p, w, space_lo, space_inv_edge, space_dims):
    """(n,3) int cells and (n,) inside flags, in the kernel's float32 arithmetic."""
    inv = np.asarray(space_inv_edge, f32)[w]
    u = ((np.asarray(p, f32) - np.asarray(space_lo, f32)[w]) * (inv[:, None] if inv.ndim else inv)).astype(f32)
    with np.errstate(invalid="ignore"):
        c = np.floor(np.nan_to_num(u, nan=-1.0)).astype(np.int64)
    inside = np.all(u >= 0, axis=1) & np.all(c < np.asarray(space_dims)[w], axis=1)
    return c, inside


def collide_count(count, slot_wind, space_lo, space_inv_edge, space_dims, space_cell_start, space_block_dims,
                  space_block_start, wind_birth, wind_pos, cell_total, block_total):
    """Returns wind_cell (N,), cell_count (C,) and block_occupied (Bk,)."""
    w = np.asarray(slot_wind)[:count]
    c, inside = cell_of(np.asarray(wind_pos)[:count], w, space_lo, space_inv_edge, space_dims)
    inside &= np.asarray(wind_birth)[:count] >= 0
    n = np.asarray(space_dims)[w]
    cell = np.asarray(space_cell_start)[w] + (c[:, 2] * n[:, 1] + c[:, 1]) * n[:, 0] + c[:, 0]
    wind_cell = np.where(inside, cell, -1).astype(np.int32)
    b = c >> BLOCK_SHIFT
    nb = np.asarray(space_block_dims)[w]
    block = np.asarray(space_block_start)[w] + (b[:, 2] * nb[:, 1] + b[:, 1]) * nb[:, 0] + b[:, 0]
    occupied = np.zeros(block_total, np.int32)
    occupied[block[inside]] = 1
    return wind_cell, np.bincount(wind_cell[inside], minlength=cell_total).astype(np.int32), occupied


def collide_scan_blocks(count, cells, block_size, cell_count):
    c = np.asarray(cell_count)[:cells]
    return np.array([c[b * block_size:(b + 1) * block_size].sum() for b in range(count)], np.int32)


def collide_scan_cells(count, cells, block_size, cell_count, block_sum):
    return np.concatenate([[0], np.cumsum(np.asarray(cell_count)[:cells])]).astype(np.int32)


def collide_scatter(count, wind_cell, cell_start, cell_count):
    """Entries grouped by cell, in slot order within a cell (the kernel's order within a cell
    is the atomics'; compare per cell as sets)."""
    cell = np.asarray(wind_cell)[:count]
    binned = np.flatnonzero(cell >= 0)
    order = binned[np.argsort(cell[binned], kind="stable")]
    return order.astype(np.int32)


def collide_gather(count, winds, space_lo, space_inv_edge, space_dims, space_cell_start, wind_radius, wind_coupling,
                   slot_wind, wind_birth, wind_pos, wind_vel, particle_tree, tree_h, particle_pos, particle_vel):
    """Note the extra slot_wind/wind_birth: brute force needs them where the kernel reads the bins."""
    x = np.asarray(particle_pos, f32)[:count]
    v = np.asarray(particle_vel, f32)[:count]
    r_particle = f32(0.5) * np.asarray(tree_h, f32)[np.asarray(particle_tree)[:count]]
    wp, wv = np.asarray(wind_pos, f32), np.asarray(wind_vel, f32)
    total = np.zeros((count, 3), np.int64)
    for w in range(winds):
        _, inside = cell_of(x, w, space_lo, space_inv_edge, space_dims)
        mine = np.flatnonzero((np.asarray(slot_wind) == w) & (np.asarray(wind_birth) >= 0))
        _, wind_inside = cell_of(wp[mine], w, space_lo, space_inv_edge, space_dims)
        mine = mine[wind_inside]
        reach = (f32(wind_radius[w]) + r_particle).astype(f32)
        for i in np.flatnonzero(inside):
            r = (wp[mine] - x[i]).astype(f32)
            d2 = (r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]).astype(f32) + r[:, 2] * r[:, 2]
            hits = mine[d2 < reach[i] * reach[i]]
            dv = (f32(wind_coupling[w]) * (wv[hits] - v[i])).astype(f32)
            total[i] += np.rint((dv * QUANTUM).astype(f32)).astype(np.int64).sum(0)
    return (total.astype(f32) * f32(1.0 / FORCE_QUANTUM)).astype(f32)
