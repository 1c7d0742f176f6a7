"""Reference for kernels/leaves.cl, in float64."""
from __future__ import annotations

import numpy as np

from .branches import drive_gain


def leaves_drive(count, drive_r_min, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                 tree_leaf_vertex_start, tree_template_leaf_vertex_start, template_leaf_vertex_particle,
                 template_leaf_vertex_R, tree_particle_start, tree_scale, tree_h, particle_accel, leaf_driver,
                 leaf_drive):
    tree = np.asarray(leaf_tree)[:count]
    tl = np.asarray(tree_template_leaf_start)[tree] + np.arange(count) - np.asarray(tree_leaf_start)[tree]
    start = np.asarray(template_leaf_vertex_start)
    a, b = start[tl], start[tl + 1]
    sizes = b - a
    leaf = np.repeat(np.arange(count), sizes)                       # one row per (leaf, vertex)
    v = np.repeat(a, sizes) + (np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    tr = tree[leaf]
    gain = drive_gain(np.asarray(template_leaf_vertex_R)[v] * np.asarray(tree_scale)[tr],
                      np.asarray(tree_h, np.float64)[tr], float(drive_r_min))
    p = np.asarray(tree_particle_start)[tr] + np.asarray(template_leaf_vertex_particle)[v]
    f = gain[:, None] * np.asarray(particle_accel, np.float64).reshape(-1, 3)[p]
    n = np.einsum("ij,ij->i", f, f)
    # the first vertex of its leaf with the largest |F| (the kernel's strict > keeps the first)
    order = np.lexsort((np.arange(len(n)), -n, leaf))
    first = order[np.concatenate([[0], np.cumsum(sizes)[:-1]])[sizes > 0]] if len(order) else order
    driver = -np.ones(count, np.int32)
    drive = np.zeros((count, 3))
    has = sizes > 0
    best = np.zeros(count, np.int64)
    best[has] = first
    ok = has.copy()
    ok[has] = n[first] > 0
    local = v[best[ok]] - np.asarray(tree_template_leaf_vertex_start)[tree[ok]]
    driver[ok] = np.asarray(tree_leaf_vertex_start)[tree[ok]] + local
    drive[ok] = f[best[ok]]
    leaf_driver[:count] = driver
    leaf_drive[:count] = drive


def leaves_integrate(count, leaf_dt, leaf_alpha, dt, leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                     leaf_d_tip, leaf_tie, leaf_vertex_tree, tree_leaf_vertex_start, tree_template_leaf_vertex_start,
                     tree_leaf_start, tree_template_leaf_start, tree_bone_start, template_leaf_vertex_leaf,
                     template_leaf_vertex_petiole, template_leaf_bone, template_spring_start, template_spring_other,
                     template_spring_weight, bone_matrix_prev, bone_matrix, leaf_vertex_rest, leaf_driver, leaf_drive,
                     leaf_vertex_pos, leaf_vertex_vel, leaf_vertex_pos_next, leaf_vertex_vel_next):
    f64 = np.float64
    k0, d0 = float(leaf_k0), float(leaf_d0)
    tree = np.asarray(leaf_vertex_tree)[:count]
    vstart = np.asarray(tree_leaf_vertex_start)[tree]
    t = np.asarray(tree_template_leaf_vertex_start)[tree] + np.arange(count) - vstart
    x = np.asarray(leaf_vertex_pos, f64)[:count]
    v = np.asarray(leaf_vertex_vel, f64)[:count]
    start = np.asarray(template_spring_start)
    sizes = start[t + 1] - start[t]
    owner = np.repeat(np.arange(count), sizes)
    e = np.repeat(start[t], sizes) + (np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    j = vstart[owner] + np.asarray(template_spring_other)[e]
    w = np.asarray(template_spring_weight, f64)[e]
    k = k0 * (float(leaf_k_tip) + (float(leaf_k_petiole) - float(leaf_k_tip)) * w)
    damp = d0 * (float(leaf_d_tip) + (float(leaf_d_petiole) - float(leaf_d_tip)) * w)
    r = x[owner] - x[j]
    d = np.linalg.norm(r, axis=1)
    X = np.asarray(leaf_vertex_rest, np.float32)
    rest = np.linalg.norm(X[owner] - X[j], axis=1).astype(f64)
    spring = -(k * np.where(d > 0, 1 - rest / np.where(d > 0, d, 1), 0))[:, None] * r - damp[:, None] * (v[owner] - v[j])
    f = np.zeros_like(x)
    np.add.at(f, owner, spring)
    leaf = np.asarray(tree_leaf_start)[tree] + np.asarray(template_leaf_vertex_leaf)[t]
    drives = np.asarray(leaf_driver)[leaf] == np.arange(count)
    f[drives] += np.asarray(leaf_drive, f64)[leaf[drives]]
    if leaf_tie > 0:
        pet = np.flatnonzero(np.asarray(template_leaf_vertex_petiole)[t] == 1)
        tleaf = np.asarray(tree_template_leaf_start)[tree[pet]] + np.asarray(template_leaf_vertex_leaf)[t[pet]]
        bone = np.asarray(tree_bone_start)[tree[pet]] + np.asarray(template_leaf_bone)[tleaf]
        rest_p = np.asarray(leaf_vertex_rest, f64)[pet]

        def apply(m):
            m = np.asarray(m, f64).reshape(-1, 3, 4)[bone]
            return np.einsum("nij,nj->ni", m[:, :, :3], rest_p) + m[:, :, 3]

        before, after = apply(bone_matrix_prev), apply(bone_matrix)
        target = before + float(leaf_alpha) * (after - before)
        f[pet] -= float(leaf_tie) * k0 * float(leaf_k_petiole) * (x[pet] - target) \
            + d0 * float(leaf_d_petiole) * (v[pet] - (after - before) / float(dt))
    v_new = v + float(leaf_dt) * f
    leaf_vertex_pos_next[:count] = x + float(leaf_dt) * v_new
    leaf_vertex_vel_next[:count] = v_new
