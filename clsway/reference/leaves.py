"""Reference for kernels/leaves.cl, in float64."""
from __future__ import annotations

import numpy as np

from ..constants import LIMIT_TOLERANCE
from ..indexing import start_offsets
from .branches import drive_gain


def _vertex_bone(tree, t, tree_template_leaf_start, template_leaf_vertex_leaf, tree_bone_start, template_leaf_bone):
    """The bone each leaf vertex (its tree, its template index) grows on: its leaf's twig."""
    tleaf = np.asarray(tree_template_leaf_start)[tree] + np.asarray(template_leaf_vertex_leaf)[t]
    return np.asarray(tree_bone_start)[tree] + np.asarray(template_leaf_bone)[tleaf]


def _carried(bone_matrix, bone, rest):
    """Where the bones (n,) carry rest points (n,3), in float64."""
    m = np.asarray(bone_matrix, np.float64).reshape(-1, 3, 4)[bone]
    return np.einsum("nij,nj->ni", m[:, :, :3], np.asarray(rest, np.float64)) + m[:, :, 3]


def flutter_hash(x: np.ndarray) -> np.ndarray:
    """kernels/leaves.cl's flutter_hash (lowbias32) on uint32 arrays."""
    x = np.asarray(x, np.uint32).copy()
    x ^= x >> np.uint32(16)
    x *= np.uint32(0x7FEB352D)
    x ^= x >> np.uint32(15)
    x *= np.uint32(0x846CA68B)
    x ^= x >> np.uint32(16)
    return x


def leaves_drive(count, drive_r_min, leaf_flutter_gain, leaf_flutter_max, leaf_flutter_crown, flutter_step, flutter_samples, leaf_tree, tree_leaf_start,
                 tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
                 tree_template_leaf_vertex_start, template_leaf_vertex_particle, template_leaf_vertex_R,
                 tree_particle_start, tree_scale, tree_h, tree_leaves_carried, tree_key, tree_transform,
                 template_leaf_normal, flutter_table, particle_accel, particle_force_big, tree_push, leaf_driver, leaf_drive,
                 leaf_flutter, leaf_flutter_twist):
    tree, tl = _template_leaves(count, leaf_tree, tree_leaf_start, tree_template_leaf_start)
    leaf, tr, v, vertex = _leaf_vertices(count, leaf_tree, tree_leaf_start, tree_template_leaf_start,
                                         template_leaf_vertex_start, tree_leaf_vertex_start,
                                         tree_template_leaf_vertex_start)
    a = np.asarray(template_leaf_vertex_start)[tl]
    sizes = np.bincount(leaf, minlength=count)
    gain = drive_gain(np.asarray(template_leaf_vertex_R)[v] * np.asarray(tree_scale)[tr],
                      np.asarray(tree_h, np.float64)[tr], float(drive_r_min))
    p = np.asarray(tree_particle_start)[tr] + np.asarray(template_leaf_vertex_particle)[v]
    f = gain[:, None] * np.asarray(particle_accel, np.float64).reshape(-1, 3)[p]
    n = np.einsum("ij,ij->i", f, f)
    # the first vertex of its leaf with the largest |F| (the kernel's strict > keeps the first)
    order = np.lexsort((np.arange(len(n)), -n, leaf))
    first = order[start_offsets(sizes, np.int64)[:-1][sizes > 0]] if len(order) else order
    driver = -np.ones(count, np.int32)
    drive = np.zeros((count, 3))
    has = sizes > 0
    best = np.zeros(count, np.int64)
    best[has] = first
    ok = has.copy()
    ok[has] = n[first] > 0
    driver[ok] = vertex[best[ok]]
    drive[ok] = f[best[ok]]
    carried = np.asarray(tree_leaves_carried)[tree] == 1  # leaves on their twigs: no driver
    driver[carried], drive[carried] = -1, 0.0
    leaf_driver[:count] = driver
    leaf_drive[:count] = drive
    flap, twist = np.zeros((count, 3)), np.zeros((count, 3))
    if leaf_flutter_gain > 0:
        p0 = np.asarray(tree_particle_start)[tree] + np.asarray(template_leaf_vertex_particle)[a]
        from ..constants import TREE_PUSH_QUANTUM
        start = np.asarray(tree_particle_start)
        crown = np.asarray(tree_push, np.float64)[tree] / TREE_PUSH_QUANTUM / (start[tree + 1] - start[tree])
        push = np.linalg.norm(np.asarray(particle_force_big, np.float64).reshape(-1, 3)[p0], axis=1) \
            + float(leaf_flutter_crown) * crown
        in_tree = (np.arange(count) - np.asarray(tree_leaf_start)[tree]).astype(np.uint32)
        key = np.asarray(tree_key, np.uint32)[tree] * np.uint32(0x9E3779B9) + in_tree
        n_samples = int(flutter_samples)
        k1 = (flutter_hash(key) % np.uint32(n_samples)).astype(np.int64) + int(flutter_step)
        k1 = np.where(k1 >= n_samples, k1 - n_samples, k1)
        k2 = k1 + n_samples // 2
        k2 = np.where(k2 >= n_samples, k2 - n_samples, k2)
        m = np.asarray(tree_transform, np.float64).reshape(-1, 3, 4)[tree, :, :3]
        normal = np.einsum("nij,nj->ni", m, np.asarray(template_leaf_normal, np.float64).reshape(-1, 3)[tl])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        table = np.asarray(flutter_table, np.float64)
        on = (push > 0) & ~carried
        drive = float(leaf_flutter_gain) * push
        scale = drive / (1.0 + drive / float(leaf_flutter_max))
        flap[on] = (scale * table[k1])[on, None] * normal[on]
        twist[on] = (scale * table[k2])[on, None] * normal[on]
    leaf_flutter[:count] = flap
    leaf_flutter_twist[:count] = twist


def _runs(first, sizes):
    """The entries of runs (n,) that start at ``first`` and hold ``sizes`` entries, run after run:
    each entry's run and its index."""
    owner = np.repeat(np.arange(len(sizes)), sizes)
    return owner, np.repeat(first, sizes) + (np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes))


def _template_leaves(count, leaf_tree, tree_leaf_start, tree_template_leaf_start):
    """The tree and the template leaf of each of the first ``count`` leaves."""
    tree = np.asarray(leaf_tree)[:count]
    return tree, np.asarray(tree_template_leaf_start)[tree] + np.arange(count) - np.asarray(tree_leaf_start)[tree]


def _leaf_vertices(count, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                   tree_leaf_vertex_start, tree_template_leaf_vertex_start):
    """Every vertex of the first ``count`` leaves, in the leaves' order: its leaf, its tree, its
    template index and its forest index."""
    tree, tl = _template_leaves(count, leaf_tree, tree_leaf_start, tree_template_leaf_start)
    start = np.asarray(template_leaf_vertex_start)
    leaf, t = _runs(start[tl], start[tl + 1] - start[tl])
    vtree = tree[leaf]
    vertex = np.asarray(tree_leaf_vertex_start)[vtree] + t - np.asarray(tree_template_leaf_vertex_start)[vtree]
    return leaf, vtree, t, vertex


def leaves_integrate(count, leaf_dt, leaf_alpha, dt, leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                     leaf_d_tip, leaf_tie, leaf_flutter_gain, leaf_hold, tree_leaves_carried, tree_leaf_lanes, leaf_tree,
                     tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
                     tree_template_leaf_vertex_start, tree_bone_start, template_leaf_vertex_petiole, template_leaf_bone,
                     template_spring_start, template_spring_other, template_spring_weight, template_leaf_vertex_across,
                     bone_matrix_prev, bone_matrix, leaf_vertex_rest, leaf_driver, leaf_drive, leaf_flutter,
                     leaf_flutter_twist, leaf_vertex_pos, leaf_vertex_vel, leaf_vertex_pos_next, leaf_vertex_vel_next):
    """Per vertex, its springs seen from its end (the kernel evaluates each once and gives it to
    both ends: the same sum in exact arithmetic), in float64. tree_leaf_lanes only chooses how the
    kernel steps the leaves (8 as vector lanes, or one by one), never what it gets."""
    f64 = np.float64
    k0, d0 = float(leaf_k0), float(leaf_d0)
    leaf, tree, t, vertex = _leaf_vertices(count, leaf_tree, tree_leaf_start, tree_template_leaf_start,
                                           template_leaf_vertex_start, tree_leaf_vertex_start,
                                           tree_template_leaf_vertex_start)
    vstart = np.asarray(tree_leaf_vertex_start)[tree]
    x = np.asarray(leaf_vertex_pos, f64)[vertex]
    v = np.asarray(leaf_vertex_vel, f64)[vertex]
    start = np.asarray(template_spring_start)
    owner, e = _runs(start[t], start[t + 1] - start[t])
    j = vstart[owner] + np.asarray(template_spring_other)[e]
    w = np.asarray(template_spring_weight, f64)[e]
    k = k0 * (float(leaf_k_tip) + (float(leaf_k_petiole) - float(leaf_k_tip)) * w)
    damp = d0 * (float(leaf_d_tip) + (float(leaf_d_petiole) - float(leaf_d_tip)) * w)
    pos = np.asarray(leaf_vertex_pos, f64)
    r = x[owner] - pos[j]
    d = np.linalg.norm(r, axis=1)
    X = np.asarray(leaf_vertex_rest, np.float32)
    rest = np.linalg.norm(X[vertex[owner]] - X[j], axis=1).astype(f64)
    spring = -(k * np.where(d > 0, 1 - rest / np.where(d > 0, d, 1), 0))[:, None] * r \
        - damp[:, None] * (v[owner] - np.asarray(leaf_vertex_vel, f64)[j])
    f = np.zeros_like(x)
    np.add.at(f, owner, spring)
    drives = np.asarray(leaf_driver)[leaf] == vertex
    f[drives] += np.asarray(leaf_drive, f64)[leaf[drives]]
    tl = _template_leaves(count, leaf_tree, tree_leaf_start, tree_template_leaf_start)[1][leaf]
    bone = np.asarray(tree_bone_start)[tree] + np.asarray(template_leaf_bone)[tl]
    rest_v = np.asarray(leaf_vertex_rest, f64)[vertex]
    blade = np.flatnonzero(np.asarray(template_leaf_vertex_petiole)[t] == 0)
    if leaf_flutter_gain > 0:
        across = np.asarray(template_leaf_vertex_across, f64)[t[blade]][:, None]
        f[blade] += np.asarray(leaf_flutter, f64)[leaf[blade]] + across * np.asarray(leaf_flutter_twist, f64)[leaf[blade]]
    if leaf_hold > 0:
        before = _carried(bone_matrix_prev, bone[blade], rest_v[blade])
        after = _carried(bone_matrix, bone[blade], rest_v[blade])
        f[blade] -= float(leaf_hold) * (x[blade] - (before + float(leaf_alpha) * (after - before)))
    if leaf_tie > 0:
        pet = np.flatnonzero(np.asarray(template_leaf_vertex_petiole)[t] == 1)
        before, after = _carried(bone_matrix_prev, bone[pet], rest_v[pet]), _carried(bone_matrix, bone[pet], rest_v[pet])
        target = before + float(leaf_alpha) * (after - before)
        f[pet] -= float(leaf_tie) * k0 * float(leaf_k_petiole) * (x[pet] - target) \
            + d0 * float(leaf_d_petiole) * (v[pet] - (after - before) / float(dt))
    v_new = v + float(leaf_dt) * f
    x_new = x + float(leaf_dt) * v_new
    carried = np.flatnonzero(np.asarray(tree_leaves_carried)[tree] == 1)  # riding on their twigs' bones
    if len(carried):
        before = _carried(bone_matrix_prev, bone[carried], rest_v[carried])
        after = _carried(bone_matrix, bone[carried], rest_v[carried])
        x_new[carried] = before + float(leaf_alpha) * (after - before)
        v_new[carried] = (after - before) / float(dt)
    leaf_vertex_pos_next[vertex] = x_new
    leaf_vertex_vel_next[vertex] = v_new


def _limit_order(count, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                 tree_leaf_vertex_start, tree_template_leaf_vertex_start, template_spring_start, template_spring_other,
                 template_spring_limited):
    """The kernel's Gauss-Seidel order, as arrays: per constraint its leaf, its slot (rank within
    the leaf), forest vertices i (lower end) and j and their template indices; and per leaf
    vertex its leaf, template index and forest index."""
    leaf, vtree, t, vertex = _leaf_vertices(count, leaf_tree, tree_leaf_start, tree_template_leaf_start,
                                            template_leaf_vertex_start, tree_leaf_vertex_start,
                                            tree_template_leaf_vertex_start)
    tbase = np.asarray(tree_template_leaf_vertex_start)[vtree]
    vbase = np.asarray(tree_leaf_vertex_start)[vtree]
    s_start = np.asarray(template_spring_start)
    owner, e = _runs(s_start[t], s_start[t + 1] - s_start[t])
    lj = np.asarray(template_spring_other)[e]
    li = (t - tbase)[owner]
    keep = (np.asarray(template_spring_limited)[e] == 1) & (lj > li)
    owner, lj, li = owner[keep], lj[keep], li[keep]
    c_leaf = leaf[owner]
    first = np.searchsorted(c_leaf, np.arange(count))
    slot = np.arange(len(c_leaf)) - first[c_leaf]
    return c_leaf, slot, vbase[owner] + li, vbase[owner] + lj, t[owner], tbase[owner] + lj, leaf, t, vertex


def _backward_slots(c_leaf, ci):
    """Each constraint's rank within its leaf when the leaf's vertices are swept backwards (the
    springs of one vertex keep their CSR order)."""
    n = len(c_leaf)
    if n == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((np.arange(n), -ci, c_leaf))  # by leaf, lower-end vertex descending, CSR order
    first = np.searchsorted(c_leaf[order], c_leaf[order])
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - first
    return rank


def leaves_limit(count, leaf_dt, leaf_alpha, leaf_strain_limit, leaf_petiole_slack, leaf_limit_iterations,
                 tree_leaves_carried, tree_leaf_lanes, leaf_tree,
                 tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
                 tree_template_leaf_vertex_start, template_leaf_vertex_petiole, template_leaf_bone, tree_bone_start,
                 template_spring_start, template_spring_other, template_spring_limited, bone_matrix_prev, bone_matrix,
                 leaf_vertex_rest, leaf_vertex_pos, leaf_vertex_vel):
    """Gauss-Seidel within each leaf, vectorised across leaves: the constraints of one rank in
    every leaf at once (leaves share no vertex). In float64. tree_leaf_lanes, as in
    leaves_integrate, only chooses how the kernel steps the leaves."""
    f64 = np.float64
    c_leaf, slot, ci, cj, ti, tj, leaf, t, vertex = _limit_order(
        count, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
        tree_template_leaf_vertex_start, template_spring_start, template_spring_other, template_spring_limited)
    x = np.asarray(leaf_vertex_pos, f64).copy()
    x_before = x.copy()
    petiole = np.asarray(template_leaf_vertex_petiole)
    rest = np.asarray(leaf_vertex_rest, np.float32)
    if leaf_petiole_slack >= 0:
        pet = petiole[t] == 1
        i = vertex[pet]
        tree = np.asarray(leaf_tree)[leaf[pet]]
        tl = _template_leaves(count, leaf_tree, tree_leaf_start, tree_template_leaf_start)[1][leaf[pet]]
        bone = np.asarray(tree_bone_start)[tree] + np.asarray(template_leaf_bone)[tl]
        before, after = _carried(bone_matrix_prev, bone, rest[i]), _carried(bone_matrix, bone, rest[i])
        target = before + float(leaf_alpha) * (after - before)
        d = x[i] - target
        dl = np.linalg.norm(d, axis=1)
        far = dl > float(leaf_petiole_slack)
        x[i[far]] = target[far] + (float(leaf_petiole_slack) / dl[far])[:, None] * d[far]
    if leaf_strain_limit > 0 and len(ci):
        s = float(leaf_strain_limit)
        wi, wj = np.where(petiole[ti] == 1, 0.0, 1.0), np.where(petiole[tj] == 1, 0.0, 1.0)
        L0 = np.linalg.norm(rest[ci] - rest[cj], axis=1).astype(f64)
        # the kernel's passes: vertices forwards, then backwards (each vertex's springs in CSR order)
        owner_rank = _backward_slots(c_leaf, ci)
        active = np.ones(count, bool)  # leaves still iterating (the kernel's early exit, per leaf)
        for p in range(int(leaf_limit_iterations)):
            order_slot = slot if p % 2 == 0 else owner_rank
            violated = np.zeros(count, bool)
            for k in range(int(order_slot.max()) + 1):
                sel = np.flatnonzero((order_slot == k) & (wi + wj > 0) & active[c_leaf])
                i, j = ci[sel], cj[sel]
                d = x[i] - x[j]
                length = np.linalg.norm(d, axis=1)
                hi, lo = L0[sel] * (1 + s), L0[sel] * (1 - s)
                excess = np.where(length > hi, length - hi, np.where(length < lo, length - lo, 0.0))
                act = (excess != 0) & (length > 0)
                violated[c_leaf[sel][act & (np.abs(excess) > LIMIT_TOLERANCE * L0[sel])]] = True
                corr = (excess[act] / (length[act] * (wi[sel][act] + wj[sel][act])))[:, None] * d[act]
                x[i[act]] -= wi[sel][act][:, None] * corr
                x[j[act]] += wj[sel][act][:, None] * corr
            active &= violated
            if not active.any():
                break
    carried = np.asarray(tree_leaves_carried)[np.asarray(leaf_tree)[leaf]] == 1  # the kernel leaves these be
    x[vertex[carried]] = x_before[vertex[carried]]
    moved = np.flatnonzero(np.any(x != x_before, axis=1))
    leaf_vertex_vel[moved] = np.asarray(leaf_vertex_vel, f64)[moved] + (x[moved] - x_before[moved]) / float(leaf_dt)
    leaf_vertex_pos[moved] = x[moved]


def leaves_carry(count, leaf_vertex_tree, tree_leaf_vertex_start, tree_template_leaf_vertex_start,
                 tree_template_leaf_start, tree_bone_start, template_leaf_vertex_leaf, template_leaf_bone, bone_matrix,
                 leaf_vertex_rest, leaf_vertex_pos, leaf_vertex_vel):
    tree = np.asarray(leaf_vertex_tree)[:count]
    t = np.asarray(tree_template_leaf_vertex_start)[tree] + np.arange(count) - np.asarray(tree_leaf_vertex_start)[tree]
    bone = _vertex_bone(tree, t, tree_template_leaf_start, template_leaf_vertex_leaf, tree_bone_start, template_leaf_bone)
    leaf_vertex_pos[:count] = _carried(bone_matrix, bone, np.asarray(leaf_vertex_rest)[:count])
    leaf_vertex_vel[:count] = 0
