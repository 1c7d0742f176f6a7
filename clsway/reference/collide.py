"""Reference for kernels/collide.cl, in the kernel's float32, vectorised. The gather reads the
bins like the kernel; :func:`gather_brute_force` tests every (voxel particle, wind particle) pair
instead, O(P N), so that tests can check the binning and the sum together."""
from __future__ import annotations

import itertools

import numpy as np

from ..constants import FORCE_QUANTUM
from ..indexing import start_offsets

QUANTUM = np.float32(FORCE_QUANTUM)
f32 = np.float32


def cell_of(p, w, space_lo, space_inv_edge, space_dims):
    """(n,3) int cells and (n,) inside flags of points p (n,3) in wind w's space (scalar or (n,))."""
    inv = np.asarray(space_inv_edge, f32)[w]
    u = ((np.asarray(p, f32) - np.asarray(space_lo, f32).reshape(-1, 3)[w]) * (inv[:, None] if inv.ndim else inv)).astype(f32)
    with np.errstate(invalid="ignore"):
        c = np.floor(np.nan_to_num(u, nan=-1.0)).astype(np.int64)
    inside = np.all(u >= 0, axis=1) & np.all(c < np.asarray(space_dims).reshape(-1, 3)[w], axis=1)
    return c, inside


def _cell_index(c, w, space_dims, space_cell_start):
    n = np.asarray(space_dims).reshape(-1, 3)[w]
    return np.asarray(space_cell_start)[w] + (c[..., 2] * n[..., 1] + c[..., 1]) * n[..., 0] + c[..., 0]


def collide_count(count, wind_path, space_lo, space_inv_edge, space_dims, space_cell_start, wind_birth, wind_pos,
                  wind_cell, cell_count):
    w = np.asarray(wind_path)[:count]
    c, inside = cell_of(np.asarray(wind_pos).reshape(-1, 3)[:count], w, space_lo, space_inv_edge, space_dims)
    inside &= np.asarray(wind_birth)[:count] >= 0
    cell = _cell_index(c, w, space_dims, space_cell_start)
    wind_cell[:count] = np.where(inside, cell, -1)
    cell_count += np.bincount(cell[inside], minlength=len(cell_count)).astype(np.int32)


def collide_scan_blocks(count, cell_total, scan_block_size, cell_count, scan_block_sum):
    c = np.asarray(cell_count)[:cell_total].astype(np.int64)
    padded = np.zeros(count * int(scan_block_size), np.int64)
    padded[:len(c)] = c
    scan_block_sum[:count] = padded.reshape(count, -1).sum(1)


def collide_scan_cells(count, cell_total, scan_block_size, cell_count, scan_block_sum, cell_start):
    cell_start[:cell_total + 1] = start_offsets(np.asarray(cell_count)[:cell_total], np.int64)


def hit_weight(wind_vel, wind_gust, wind_path, path_drag) -> np.ndarray:
    """(n,) float32 weight of each wind particle's hits: (g |v|)^2 x its path's drag, or 1 where
    the drag is 0 (paper fidelity), in the kernel's float32 order."""
    u = np.asarray(wind_vel, f32).reshape(-1, 3)
    g = np.asarray(wind_gust, f32)
    drag = np.asarray(path_drag, f32)[np.asarray(wind_path)]
    square = ((u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1]).astype(f32) + u[:, 2] * u[:, 2]).astype(f32)
    return np.where(drag > 0, ((square * (g * g).astype(f32)).astype(f32) * drag).astype(f32), f32(1.0)).astype(f32)


def collide_scatter(count, wind_path, path_drag, wind_gust, wind_cell, cell_start, wind_pos, wind_vel, cell_count, cell_wind):
    """Position, 0, velocity, weight of the binned particles grouped by cell, in slot order within
    a cell (the kernel's order within a cell is the atomics': compare per cell as sets); the counts
    go back to 0, as the kernel's do."""
    cell = np.asarray(wind_cell)[:count]
    binned = np.flatnonzero(cell >= 0)
    order = binned[np.argsort(cell[binned], kind="stable")]
    records = np.asarray(cell_wind).reshape(-1, 8)
    records[:len(order)] = 0
    records[:len(order), 0:3] = np.asarray(wind_pos, f32).reshape(-1, 3)[order]
    records[:len(order), 4:7] = np.asarray(wind_vel, f32).reshape(-1, 3)[order]
    records[:len(order), 7] = hit_weight(np.asarray(wind_vel).reshape(-1, 3)[order], np.asarray(wind_gust)[order],
                                         np.asarray(wind_path)[order], path_drag)
    cell_count[:] = 0


def collide_near(count, cell_rows, path_count, space_dims, space_cell_start, cell_start, cell_near):
    """Per wind's space: the cells' counts, summed over each 3x3x3 neighbourhood (zero outside)."""
    counts = np.diff(np.asarray(cell_start)[:count + 1])
    for w in range(int(path_count)):
        a, b = int(space_cell_start[w]), int(space_cell_start[w + 1])
        nx, ny, nz = (int(v) for v in np.asarray(space_dims).reshape(-1, 3)[w])
        grid = np.pad(counts[a:b].reshape(nz, ny, nx), 1)
        total = sum(grid[1 + dz:1 + dz + nz, 1 + dy:1 + dy + ny, 1 + dx:1 + dx + nx]
                    for dz in (-1, 0, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1))
        cell_near[a:b] = (total > 0).reshape(-1)


def _quantized_sum(dv, owner, count):
    total = np.zeros((count, 3), np.int64)
    np.add.at(total, owner, np.rint((dv * QUANTUM).astype(f32)).astype(np.int64))
    return (total.astype(f32) * f32(1.0 / FORCE_QUANTUM)).astype(f32)


def _hits(x, wind_pos, reach):
    """Which wind particles (m,) are closer to their voxel particle (m,3) than the reach (m,)."""
    r = (wind_pos - x).astype(f32)
    d2 = (r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1]).astype(f32) + r[:, 2] * r[:, 2]
    return d2 < reach * reach


def tree_push_sum(force: np.ndarray, tree_particle_start, lattice_lanes: int) -> np.ndarray:
    """(T,) int32: each tree's sum of |F_big| as collide_gather makes it: per run of
    ``lattice_lanes`` particles (at most TREE_PUSH_LANES: a 16-lane block rounds each half) the
    lanes' float32 norms summed in order, rounded to steps of 1 / TREE_PUSH_QUANTUM, then summed
    per tree."""
    from ..constants import TREE_PUSH_LANES, TREE_PUSH_QUANTUM
    run = min(lattice_lanes, TREE_PUSH_LANES)
    f = np.asarray(force, f32).reshape(-1, 3)
    norm = np.sqrt(((f[:, 0] * f[:, 0] + f[:, 1] * f[:, 1]).astype(f32) + f[:, 2] * f[:, 2]).astype(f32)).astype(f32)
    start = np.asarray(tree_particle_start, np.int64)
    out = np.zeros(len(start) - 1, np.int64)
    for t in range(len(start) - 1):
        n = norm[start[t]:start[t + 1]]
        pad = np.zeros(-(-len(n) // run) * run, f32)
        pad[:len(n)] = n
        total = np.zeros(len(pad) // run, f32)
        for k in range(run):  # the kernel's order: lane after lane, in float32
            total = (total + pad[k::run]).astype(f32)
        q = np.rint((total * f32(TREE_PUSH_QUANTUM)).astype(f32)).astype(np.int64)
        out[t] = q[total > 0].sum()
    return out.astype(np.int32)


def collide_gather(count, lattice_blocks, path_count, space_lo, space_inv_edge, space_dims, space_cell_start,
                   path_radius, path_coupling, cell_start, cell_near, cell_wind, tree_particle_start,
                   lattice_block_tree, tree_lattice_block_start, tree_particle_radius, particle_pos, particle_vel, particle_force_big,
                   tree_push, chunk: int = 200_000, lattice_lanes: int = 8):
    """A cell with no wind particle around it holds no hit, so skipping it (as the kernel does)
    changes nothing: this walks the 3x3x3 cells of every particle inside a space, one particle at
    a time (the kernel's blocks of particles meet the same wind particles; fixed point makes the
    sums equal whatever the order)."""
    particle_tree = np.repeat(np.arange(len(tree_particle_start) - 1), np.diff(np.asarray(tree_particle_start)))
    x_all = np.asarray(particle_pos, f32).reshape(-1, 3)[:count]
    v_all = np.asarray(particle_vel, f32).reshape(-1, 3)[:count]
    r_all = np.asarray(tree_particle_radius, f32)[particle_tree[:count]]
    records = np.asarray(cell_wind, f32).reshape(-1, 8)
    wp, wv, ww = records[:, 0:3], records[:, 4:7], records[:, 7]
    start = np.asarray(cell_start)
    out = np.zeros((count, 3), f32)
    offsets = np.array(list(itertools.product((-1, 0, 1), repeat=3)))
    for lo in range(0, count, chunk):
        hi = min(lo + chunk, count)
        dv_parts, owner_parts = [], []
        for w in range(int(path_count)):
            c, inside = cell_of(x_all[lo:hi], w, space_lo, space_inv_edge, space_dims)
            idx = np.flatnonzero(inside)
            n = np.asarray(space_dims).reshape(-1, 3)[w]
            reach = (f32(path_radius[w]) + r_all[lo:hi][idx]).astype(f32)
            for o in offsets:
                cc = c[idx] + o
                ok = np.all((cc >= 0) & (cc < n), axis=1)
                p_idx, cells = idx[ok], _cell_index(cc[ok], w, space_dims, space_cell_start)
                sizes = start[cells + 1] - start[cells]
                owner = np.repeat(p_idx, sizes)
                e = np.repeat(start[cells], sizes) + (np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes))
                hit = _hits(x_all[lo:hi][owner], wp[e], np.repeat(reach[ok], sizes))
                owner, e = owner[hit], e[hit]
                push = (f32(path_coupling[w]) * ww[e]).astype(f32)
                dv_parts.append((push[:, None] * (wv[e] - v_all[lo:hi][owner])).astype(f32))
                owner_parts.append(owner)
        if dv_parts:
            out[lo:hi] = _quantized_sum(np.concatenate(dv_parts), np.concatenate(owner_parts), hi - lo)
    particle_force_big.reshape(-1, 3)[:count] = out
    tree_push[:] = np.asarray(tree_push) + tree_push_sum(out, tree_particle_start, lattice_lanes)


def gather_brute_force(count, path_count, space_lo, space_inv_edge, space_dims, path_radius, path_coupling, wind_path,
                       wind_birth, wind_pos, wind_vel, particle_tree, tree_particle_radius, particle_pos, particle_vel,
                       path_drag=None, wind_gust=None, pairs_per_chunk: int = 4_000_000):
    """F_big (count,3) from every (voxel particle, live wind particle in its space) pair: no bins."""
    x = np.asarray(particle_pos, f32).reshape(-1, 3)[:count]
    v = np.asarray(particle_vel, f32).reshape(-1, 3)[:count]
    r_particle = np.asarray(tree_particle_radius, f32)[np.asarray(particle_tree)[:count]]
    wp, wv = np.asarray(wind_pos, f32).reshape(-1, 3), np.asarray(wind_vel, f32).reshape(-1, 3)
    weight = hit_weight(wv, np.ones(len(wv), f32) if wind_gust is None else wind_gust, wind_path,
                        np.zeros(int(path_count), f32) if path_drag is None else path_drag)
    dv_parts, owner_parts = [], []
    for w in range(int(path_count)):
        _, inside = cell_of(x, w, space_lo, space_inv_edge, space_dims)
        mine = np.flatnonzero((np.asarray(wind_path) == w) & (np.asarray(wind_birth) >= 0))
        _, wind_inside = cell_of(wp[mine], w, space_lo, space_inv_edge, space_dims)
        mine = mine[wind_inside]
        reach = (f32(path_radius[w]) + r_particle).astype(f32)
        particles = np.flatnonzero(inside)
        step = max(1, pairs_per_chunk // max(len(mine), 1))
        for lo in range(0, len(particles), step):
            i = particles[lo:lo + step]
            r = (wp[mine][None, :, :] - x[i][:, None, :]).astype(f32)
            d2 = (r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1]).astype(f32) + r[..., 2] * r[..., 2]
            pi, pj = np.nonzero(d2 < (reach[i] * reach[i])[:, None])
            push = (f32(path_coupling[w]) * weight[mine[pj]]).astype(f32)
            dv_parts.append((push[:, None] * (wv[mine[pj]] - v[i[pi]])).astype(f32))
            owner_parts.append(i[pi])
    if not dv_parts:
        return np.zeros((count, 3), f32)
    return _quantized_sum(np.concatenate(dv_parts), np.concatenate(owner_parts).astype(np.int64), count)


def collide_force_norm(count, particle_force_big, particle_force_norm):
    """|F_big| per particle, as the kernel sums it: (x x + y y) + z z, unfused, then the square root."""
    f = np.asarray(particle_force_big, f32).reshape(-1, 3)[:count]
    particle_force_norm[:count] = np.sqrt((f[:, 0] * f[:, 0] + f[:, 1] * f[:, 1]) + f[:, 2] * f[:, 2])
