"""Reference for kernels/branches.cl, in float64 (state arrays updated in place)."""
from __future__ import annotations

import numpy as np

from ..constants import SKIN_BONES


def drive_gain(R, h, r_min):
    R = np.asarray(R, np.float64)
    if r_min > 0:
        return h / np.maximum(R, r_min * h)
    return np.where(R > 0, h / np.where(R > 0, R, 1.0), 0.0)


def _template_index(count, element_tree, tree_start, tree_template_start):
    tree = np.asarray(element_tree)[:count]
    return tree, np.asarray(tree_template_start)[tree] + np.arange(count) - np.asarray(tree_start)[tree]


def branches_drive(count, dt, drive_r_min, bone_damping, bone_tree, tree_bone_start, tree_template_bone_start,
                   tree_particle_start, tree_scale, tree_h, template_bone_tip_particle, template_bone_tip_R,
                   particle_accel, particle_pos, particle_rest, bone_rest_tail, tip_pos, tip_vel, tip_target, tip_home):
    f64 = np.float64
    tree, t = _template_index(count, bone_tree, tree_bone_start, tree_template_bone_start)
    p = np.asarray(tree_particle_start)[tree] + np.asarray(template_bone_tip_particle)[t]
    a = np.asarray(particle_accel, f64).reshape(-1, 3)[p]
    moved = np.asarray(particle_pos, f64).reshape(-1, 3)[p] - np.asarray(particle_rest, f64).reshape(-1, 3)[p]
    tip_home[:count] = np.asarray(bone_rest_tail, f64)[:count] + moved
    gain = drive_gain(np.asarray(template_bone_tip_R)[t] * np.asarray(tree_scale)[tree],
                      np.asarray(tree_h, f64)[tree], float(drive_r_min))
    v = np.asarray(tip_vel[:count], f64)
    v = v + float(dt) * (gain[:, None] * a - float(bone_damping) * v)
    tip_vel[:count] = v
    tip_target[:count] = np.asarray(tip_pos[:count], f64) + float(dt) * v


def rotation_between(a, b):
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -0.999999:
        axis = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
        axis = axis - np.dot(axis, a) * a
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) * c + np.outer(v, v) / (1 + c) + vx


def branches_solve(count, dt, bone_return_rate, bone_keep_length, tree_bone_start, tree_template_bone_start,
                   template_bone_parent, bone_rest_head, bone_rest_tail, tip_home, tip_target, bone_sum, tip_pos,
                   tip_vel, bone_head, bone_matrix_next):
    """One work-item per tree in the kernel: the same serial passes over each tree's bones here."""
    f64 = np.float64
    relax = 1.0 - np.exp(-float(bone_return_rate) * float(dt))
    starts = np.asarray(tree_bone_start)
    target_all = np.asarray(tip_target, f64)
    head_rest, tail_rest = np.asarray(bone_rest_head, f64), np.asarray(bone_rest_tail, f64)
    home = np.asarray(tip_home, f64)
    for tree in range(count):
        first, last = int(starts[tree]), int(starts[tree + 1])
        tfirst = int(tree_template_bone_start[tree])
        parent_of = lambda b: int(template_bone_parent[tfirst + b - first])
        target = target_all[first:last].copy()
        total = np.zeros((last - first, 4))
        heads = np.asarray(bone_head[first:last], f64)
        if relax > 0:
            target += relax * (home[first:last] - target)
        if bone_keep_length:
            for b in range(last - 1, first - 1, -1):
                i = b - first
                target[i] = (target[i] + total[i, :3]) / (1 + total[i, 3])
                p = parent_of(b)
                if p < 0:
                    continue
                h0, t0 = head_rest[b], tail_rest[b]
                length = np.linalg.norm(t0 - h0)
                if np.linalg.norm(h0 - tail_rest[first + p]) > 1e-4 * length:
                    continue
                d = target[i] - heads[i]
                dl = np.linalg.norm(d)
                d = d / dl if dl > 0 else (t0 - h0) / length
                total[p, :3] += target[i] - length * d
                total[p, 3] += 1
        matrices = np.zeros((last - first, 12))
        for b in range(first, last):
            i, p = b - first, parent_of(b)
            h0, t0 = head_rest[b], tail_rest[b]
            len0 = np.linalg.norm(t0 - h0)
            d0 = (t0 - h0) / len0
            pm = None if p < 0 else matrices[p].reshape(3, 4)
            head = h0 if p < 0 else pm[:, :3] @ h0 + pm[:, 3]
            d = target[i] - head
            length = np.linalg.norm(d)
            d = d / length if length > 0 else d0
            if bone_keep_length:
                length = len0
            tail = head + length * d
            s = length / len0
            m = rotation_between(d0, d) @ (np.eye(3) + (s - 1) * np.outer(d0, d0))
            matrices[i] = np.column_stack([m, head - m @ h0]).ravel()
            tip_vel[b] = (tail - np.asarray(tip_pos[b], f64)) / float(dt)
            tip_pos[b] = tail
            bone_head[b] = head
        tip_target[first:last] = target
        bone_sum[first:last] = total
        bone_matrix_next[first:last] = matrices


def branches_skin(count, branch_vertex_tree, tree_branch_vertex_start, tree_template_branch_vertex_start,
                  tree_bone_start, template_branch_vertex_bones, template_branch_vertex_weights,
                  template_branch_vertex_anchor, bone_matrix, branch_vertex_rest, branch_vertex_pos):
    tree, t = _template_index(count, branch_vertex_tree, tree_branch_vertex_start, tree_template_branch_vertex_start)
    p = np.asarray(branch_vertex_rest, np.float64)[:count]
    out = np.zeros_like(p)
    for k in range(SKIN_BONES):
        w = np.asarray(template_branch_vertex_weights, np.float64)[t, k]
        b = np.asarray(tree_bone_start)[tree] + np.asarray(template_branch_vertex_bones)[t, k]
        m = np.asarray(bone_matrix, np.float64).reshape(-1, 3, 4)[b]
        out += w[:, None] * (np.einsum("nij,nj->ni", m[:, :, :3], p) + m[:, :, 3])
    anchor = np.asarray(template_branch_vertex_anchor, np.float64)[t][:, None]
    branch_vertex_pos[:count] = np.where(anchor > 0, out + anchor * (p - out), out)
