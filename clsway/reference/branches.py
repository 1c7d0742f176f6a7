"""Reference for kernels/branches.cl (same arguments; state arrays updated in place)."""
from __future__ import annotations

import numpy as np


def drive_gain(R, h, r_min):
    R = np.asarray(R, np.float64)
    if r_min > 0:
        return h / np.maximum(R, r_min * h)
    return np.where(R > 0, h / np.where(R > 0, R, 1.0), 0.0)


def branches_drive(dt, r_min, damping, bone_tree, tree_bone_start, tree_template_bone_start, tree_particle_start,
                   tree_scale, tree_h, template_tip_particle, template_tip_R, particle_accel, particle_pos, particle_rest,
                   bone_rest_tail, tip_pos, tip_vel, tip_target, tip_home):
    tree = np.asarray(bone_tree)
    t = np.asarray(tree_template_bone_start)[tree] + np.arange(len(tree)) - np.asarray(tree_bone_start)[tree]
    p = np.asarray(tree_particle_start)[tree] + np.asarray(template_tip_particle)[t]
    a = np.asarray(particle_accel, np.float64)[p]
    tip_home[:] = np.asarray(bone_rest_tail, np.float64) + (np.asarray(particle_pos, np.float64)[p] - np.asarray(particle_rest, np.float64)[p])
    gain = drive_gain(np.asarray(template_tip_R)[t] * np.asarray(tree_scale)[tree], np.asarray(tree_h, np.float64)[tree], r_min)
    v = tip_vel.astype(np.float64)
    v = v + dt * (gain[:, None] * a - damping * v)
    tip_vel[:] = v
    tip_target[:] = tip_pos + dt * v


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


def branches_solve(dt, return_rate, keep_length, tree_bone_start, tree_template_bone_start, template_bone_parent,
                   bone_rest_head, bone_rest_tail, tip_home, tip_target, bone_sum, tip_pos, tip_vel, bone_head,
                   bone_matrix):
    relax = 1.0 - np.exp(-return_rate * dt)
    starts = np.asarray(tree_bone_start)
    for tree in range(len(starts) - 1):
        first, last = int(starts[tree]), int(starts[tree + 1])
        tfirst = int(tree_template_bone_start[tree])
        parent_of = lambda b: int(template_bone_parent[tfirst + b - first])
        bone_sum[first:last] = 0
        if relax > 0:
            tip_target[first:last] += relax * (tip_home[first:last] - tip_target[first:last])
        if keep_length:
            for b in range(last - 1, first - 1, -1):
                target = (tip_target[b] + bone_sum[b, :3]) / (1 + bone_sum[b, 3])
                tip_target[b] = target
                p = parent_of(b)
                if p < 0:
                    continue
                h0, t0 = bone_rest_head[b].astype(np.float64), bone_rest_tail[b].astype(np.float64)
                length = np.linalg.norm(t0 - h0)
                if np.linalg.norm(h0 - bone_rest_tail[first + p]) > 1e-4 * length:
                    continue
                d = target - bone_head[b]
                dl = np.linalg.norm(d)
                d = d / dl if dl > 0 else (t0 - h0) / length
                bone_sum[first + p, :3] += target - length * d
                bone_sum[first + p, 3] += 1
        for b in range(first, last):
            p = parent_of(b)
            h0, t0 = bone_rest_head[b].astype(np.float64), bone_rest_tail[b].astype(np.float64)
            len0 = np.linalg.norm(t0 - h0)
            d0 = (t0 - h0) / len0
            pm = None if p < 0 else bone_matrix[first + p].reshape(3, 4).astype(np.float64)
            head = h0 if p < 0 else pm[:, :3] @ h0 + pm[:, 3]
            d = tip_target[b] - head
            length = np.linalg.norm(d)
            d = d / length if length > 0 else d0
            if keep_length:
                length = len0
            tail = head + length * d
            s = length / len0
            m = rotation_between(d0, d) @ (np.eye(3) + (s - 1) * np.outer(d0, d0))
            bone_matrix[b] = np.column_stack([m, head - m @ h0]).ravel()
            tip_vel[b] = (tail - tip_pos[b]) / dt
            tip_pos[b] = tail
            bone_head[b] = head


def branches_skin(vertex_tree, tree_vertex_start, tree_template_vertex_start, tree_bone_start, template_vertex_bones,
                  template_vertex_weights, bone_matrix, vertex_rest):
    tree = np.asarray(vertex_tree)
    t = np.asarray(tree_template_vertex_start)[tree] + np.arange(len(tree)) - np.asarray(tree_vertex_start)[tree]
    p = np.asarray(vertex_rest, np.float64)
    out = np.zeros_like(p)
    for k in range(4):
        w = np.asarray(template_vertex_weights, np.float64)[t, k]
        b = np.asarray(tree_bone_start)[tree] + np.asarray(template_vertex_bones)[t, k]
        m = np.asarray(bone_matrix, np.float64)[b].reshape(-1, 3, 4)
        out += w[:, None] * (np.einsum("nij,nj->ni", m[:, :, :3], p) + m[:, :, 3])
    return out.astype(np.float32)
