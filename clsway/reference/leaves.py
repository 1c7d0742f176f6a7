"""Reference for kernels/leaves.cl (same arguments)."""
from __future__ import annotations

import numpy as np

from .branches import drive_gain


def leaves_drive(r_min, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                 tree_vertex_start, tree_template_vertex_start, template_vertex_particle, template_vertex_R,
                 tree_particle_start, tree_scale, tree_h, particle_accel):
    """Returns leaf_driver (L,) int32 and leaf_drive (L,3) float32."""
    L = len(leaf_tree)
    driver = -np.ones(L, np.int32)
    drive = np.zeros((L, 3), np.float32)
    acc = np.asarray(particle_accel, np.float64)
    for l in range(L):
        tree = int(leaf_tree[l])
        tl = int(tree_template_leaf_start[tree] + l - tree_leaf_start[tree])
        a, b = int(template_leaf_vertex_start[tl]), int(template_leaf_vertex_start[tl + 1])
        vb = int(tree_template_vertex_start[tree])
        v = np.arange(a, b)
        f = drive_gain(np.asarray(template_vertex_R)[v] * tree_scale[tree], float(tree_h[tree]), r_min)[:, None] \
            * acc[tree_particle_start[tree] + np.asarray(template_vertex_particle)[v]]
        n = np.einsum("ij,ij->i", f, f)
        if n.max() > 0:
            k = int(np.argmax(n))
            driver[l] = tree_vertex_start[tree] + a - vb + k
            drive[l] = f[k]
    return driver, drive


def leaves_integrate(dt, alpha, step_dt, k0, k_petiole, k_tip, d0, d_petiole, d_tip, tie, vertex_tree,
                     tree_vertex_start, tree_template_vertex_start, tree_leaf_start, tree_template_leaf_start,
                     tree_bone_start, template_vertex_leaf, template_vertex_petiole, template_leaf_bone,
                     template_spring_start, template_spring_other, template_spring_weight,
                     bone_matrix_prev, bone_matrix, vertex_rest, leaf_driver, leaf_drive, pos_in, vel_in):
    """Returns pos_out, vel_out (N,3) float32."""
    tree = np.asarray(vertex_tree)
    N = len(tree)
    vstart = np.asarray(tree_vertex_start)[tree]
    t = np.asarray(tree_template_vertex_start)[tree] + np.arange(N) - vstart
    x, v = np.asarray(pos_in, np.float64), np.asarray(vel_in, np.float64)
    start = np.asarray(template_spring_start)
    count = start[t + 1] - start[t]
    owner = np.repeat(np.arange(N), count)
    e = np.concatenate([np.arange(start[a], start[a + 1]) for a in t]) if N else np.zeros(0, int)
    j = vstart[owner] + np.asarray(template_spring_other)[e]
    w = np.asarray(template_spring_weight, np.float64)[e]
    k = k0 * (k_tip + (k_petiole - k_tip) * w)
    damp = d0 * (d_tip + (d_petiole - d_tip) * w)
    r = x[owner] - x[j]
    d = np.linalg.norm(r, axis=1)
    X = np.asarray(vertex_rest, np.float32)
    rest = np.linalg.norm(X[owner] - X[j], axis=1).astype(np.float64)
    spring = -(k * np.where(d > 0, 1 - rest / np.where(d > 0, d, 1), 0))[:, None] * r - damp[:, None] * (v[owner] - v[j])
    f = np.zeros_like(x)
    np.add.at(f, owner, spring)
    leaf = np.asarray(tree_leaf_start)[tree] + np.asarray(template_vertex_leaf)[t]
    drives = np.asarray(leaf_driver)[leaf] == np.arange(N)
    f[drives] += np.asarray(leaf_drive, np.float64)[leaf[drives]]
    if tie > 0:
        pet = np.flatnonzero(np.asarray(template_vertex_petiole)[t] == 1)
        tleaf = np.asarray(tree_template_leaf_start)[tree[pet]] + np.asarray(template_vertex_leaf)[t[pet]]
        bone = np.asarray(tree_bone_start)[tree[pet]] + np.asarray(template_leaf_bone)[tleaf]
        rest_p = np.asarray(vertex_rest, np.float64)[pet]

        def apply(m):
            m = np.asarray(m, np.float64)[bone].reshape(-1, 3, 4)
            return np.einsum("nij,nj->ni", m[:, :, :3], rest_p) + m[:, :, 3]

        before, after = apply(bone_matrix_prev), apply(bone_matrix)
        target = before + alpha * (after - before)
        f[pet] -= tie * k0 * k_petiole * (x[pet] - target) + d0 * d_petiole * (v[pet] - (after - before) / step_dt)
    v_new = v + dt * f
    return (x + dt * v_new).astype(np.float32), v_new.astype(np.float32)
