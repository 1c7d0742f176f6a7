"""Reference for kernels/contacts.cl, in the kernel's float32, vectorised over the (element,
candidate) pairs the grid lists. Within a cell the entries are in bone order (the kernel's are in
its atomics' order: compare per cell as sets); every other output is order-free, as in the kernel."""
from __future__ import annotations

import numpy as np

from ..constants import (CONTACT_BISECTIONS, CONTACT_MARGIN, CONTACT_QUANTUM, CONTACT_ROUNDS, CONTACT_TURN_SAMPLES,
                         SKIN_BONES)

f32 = np.float32


def _rows(a, width):
    return np.asarray(a).reshape(-1, width)


def _tree_local(index, element_tree, tree_start, tree_template_start):
    tree = np.asarray(element_tree)[index]
    return tree, np.asarray(tree_template_start)[tree] + index - np.asarray(tree_start)[tree]


def _dot(a, b):
    return (a * b).sum(axis=-1, dtype=f32)


def _grid_cell(p, contact_grid_lo, inv_edge, contact_grid_dims):
    u = ((np.asarray(p, f32) - np.asarray(contact_grid_lo, f32)) * f32(inv_edge)).astype(f32)
    return np.clip(np.floor(u), 0, np.asarray(contact_grid_dims) - 1).astype(np.int64)


def _grid_index(c, contact_grid_dims):
    n = np.asarray(contact_grid_dims, np.int64)
    return (c[..., 2] * n[1] + c[..., 1]) * n[0] + c[..., 0]


def _capsules(bone_capsule):
    c = _rows(bone_capsule, 8).astype(f32)
    return c[:, 0:3], c[:, 4:7], c[:, 3]


def _boxes(bone_capsule):
    head, tail, r = _capsules(bone_capsule)
    return np.minimum(head, tail) - r[:, None], np.maximum(head, tail) + r[:, None]


def _box_cells(count, bone_capsule, contact_grid_lo, inv_edge, contact_grid_dims):
    """(bone, cell x, y, z) of every cell each of the first ``count`` capsules' boxes touches."""
    lo, hi = _boxes(bone_capsule)
    a = _grid_cell(lo[:count], contact_grid_lo, inv_edge, contact_grid_dims)
    b = _grid_cell(hi[:count], contact_grid_lo, inv_edge, contact_grid_dims)
    n = b - a + 1
    total = n.prod(axis=1)
    bone = np.repeat(np.arange(count), total)
    k = np.arange(total.sum()) - np.repeat(np.cumsum(total) - total, total)
    nx, ny = n[bone, 0], n[bone, 1]
    cell = a[bone] + np.stack([k % nx, (k // nx) % ny, k // (nx * ny)], axis=1)
    return bone, cell


def _closest_on_segment(p, a, b):
    d = (b - a).astype(f32)
    dd = _dot(d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(dd > 0, np.clip(_dot(p - a, d) / np.where(dd > 0, dd, f32(1)), 0, 1), 0).astype(f32)
    return (a + s[:, None] * d).astype(f32)


def _closest_between_segments(p1, q1, p2, q2):
    d1, d2, r = (q1 - p1).astype(f32), (q2 - p2).astype(f32), (p1 - p2).astype(f32)
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    eps = f32(1e-12)
    safe = lambda x: np.where(x > 0, x, f32(1))
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = (a * e - b * b).astype(f32)
        s = np.where(denom > 0, np.clip((b * f - c * e) / safe(denom), 0, 1), 0).astype(f32)
        t = ((b * s + f) / safe(e)).astype(f32)
        low, high = t < 0, t > 1
        s = np.where(low, np.clip(-c / safe(a), 0, 1), np.where(high, np.clip((b - c) / safe(a), 0, 1), s)).astype(f32)
        t = np.clip(t, 0, 1).astype(f32)
        # degenerate segments
        only_second = (a <= eps) & (e > eps)
        only_first = (a > eps) & (e <= eps)
        both = (a <= eps) & (e <= eps)
        t = np.where(only_second, np.clip(f / safe(e), 0, 1), np.where(only_first | both, 0, t)).astype(f32)
        s = np.where(only_second | both, 0, np.where(only_first, np.clip(-c / safe(a), 0, 1), s)).astype(f32)
    return (p1 + s[:, None] * d1).astype(f32), (p2 + t[:, None] * d2).astype(f32)


def _away(p, q):
    d = (p - q).astype(f32)
    length = np.sqrt(_dot(d, d)).astype(f32)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(length[:, None] > 0, d / np.where(length > 0, length, f32(1))[:, None], np.array([0, 1, 0], f32))
    return n.astype(f32), length


def _deepest(owner, depth, n, count):
    """Per owner, the candidate with the largest depth, ties to the larger n.x, n.y, n.z (the
    kernel's order); (count,) depth (0 where none), (count,3) normal and (count,) the index of
    the candidate picked (-1 where none)."""
    best, best_n, picked = np.zeros(count, f32), np.zeros((count, 3), f32), np.full(count, -1)
    if len(owner):
        order = np.lexsort((n[:, 2], n[:, 1], n[:, 0], depth, owner))
        last = np.r_[owner[order][1:] != owner[order][:-1], True]
        pick = order[last]
        best[owner[pick]], best_n[owner[pick]], picked[owner[pick]] = depth[pick], n[pick], pick
    return best, best_n, picked


def _cell_candidates(cells, contact_cell_start, contact_cell_entry):
    """(owner index, entry bone) for every entry of each owner's cell."""
    start = np.asarray(contact_cell_start, np.int64)
    first, size = start[cells], start[cells + 1] - start[cells]
    owner = np.repeat(np.arange(len(cells)), size)
    k = np.arange(size.sum()) - np.repeat(np.cumsum(size) - size, size)
    return owner, np.asarray(contact_cell_entry)[first[owner] + k]


def contacts_capsules(count, bone_tree, tree_bone_start, tree_template_bone_start, template_bone_radius, tree_scale,
                      bone_rest_head, bone_rest_tail, bone_matrix, bone_capsule):
    index = np.arange(count)
    tree, t = _tree_local(index, bone_tree, tree_bone_start, tree_template_bone_start)
    m = _rows(bone_matrix, 12)[:count].reshape(-1, 3, 4).astype(f32)
    apply = lambda p: (np.einsum("nij,nj->ni", m[:, :, :3], np.asarray(p, f32)[:count]) + m[:, :, 3]).astype(f32)
    out = _rows(bone_capsule, 8)
    out[:count, 0:3] = apply(bone_rest_head)
    out[:count, 3] = np.asarray(template_bone_radius, f32)[t] * np.asarray(tree_scale, f32)[tree]
    out[:count, 4:7] = apply(bone_rest_tail)
    out[:count, 7] = 0


def contacts_count(count, contact_inv_edge, bone_capsule, contact_grid_lo, contact_grid_dims, contact_cell_count):
    _, cell = _box_cells(count, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims)
    contact_cell_count += np.bincount(_grid_index(cell, contact_grid_dims), minlength=len(contact_cell_count)).astype(np.int32)


def contacts_scatter(count, contact_inv_edge, contact_entry_capacity, bone_capsule, contact_grid_lo, contact_grid_dims,
                     contact_cell_start, contact_cell_count, contact_cell_entry):
    bone, cell = _box_cells(count, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims)
    index = _grid_index(cell, contact_grid_dims)
    order = np.lexsort((bone, index))
    index, bone = index[order], bone[order]
    rank = np.arange(len(index)) - np.searchsorted(index, index)
    slot = np.asarray(contact_cell_start)[index] + rank
    keep = slot < contact_entry_capacity
    contact_cell_entry[slot[keep]] = bone[keep]
    contact_cell_count[index] = 0


def _rest_touch(i, j, tree, tree_bone_start, tree_template_bone_start, template_bone_radius, tree_scale, bone_rest_head,
                bone_rest_tail):
    """Whether bones i and j (of tree ``tree`` each) touch in the rest pose."""
    head, tail = _rows(bone_rest_head, 3).astype(f32), _rows(bone_rest_tail, 3).astype(f32)
    c1, c2 = _closest_between_segments(head[i], tail[i], head[j], tail[j])
    radius = np.asarray(template_bone_radius, f32)
    first, base = np.asarray(tree_template_bone_start)[tree], np.asarray(tree_bone_start)[tree]
    reach = ((radius[first + i - base] + radius[first + j - base]) * np.asarray(tree_scale, f32)[tree]).astype(f32)
    d = (c1 - c2).astype(f32)
    return np.sqrt(_dot(d, d)) < reach


def contacts_branches(count, contact_inv_edge, bone_tree, tree_bone_start, tree_template_bone_start, template_bone_radius,
                      tree_scale, bone_rest_head, bone_rest_tail, bone_capsule, contact_grid_lo, contact_grid_dims,
                      contact_cell_start, contact_cell_entry, bone_contact_push, bone_contact_pairs):
    owner, cell = _box_cells(count, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims)
    slot, other = _cell_candidates(_grid_index(cell, contact_grid_dims), contact_cell_start, contact_cell_entry)
    i, j, here = owner[slot], other, cell[slot]
    tree = np.asarray(bone_tree)
    keep = i != j
    i, j, here = i[keep], j[keep], here[keep]
    lo, _ = _boxes(bone_capsule)
    home = _grid_cell(np.maximum(lo[i], lo[j]), contact_grid_lo, contact_inv_edge, contact_grid_dims)
    once = np.all(home == here, axis=1)
    i, j = i[once], j[once]
    head, tail, r = _capsules(bone_capsule)
    c1, c2 = _closest_between_segments(head[i], tail[i], head[j], tail[j])
    n, distance = _away(c1, c2)
    depth = (r[i] + r[j] - distance).astype(f32)
    hit = depth > 0
    i, j, n, depth = i[hit], j[hit], n[hit], depth[hit]
    same = tree[i] == tree[j]
    touch = np.zeros(len(i), bool)
    at = np.flatnonzero(same)
    touch[at] = _rest_touch(i[at], j[at], tree[i[at]], tree_bone_start, tree_template_bone_start, template_bone_radius,
                            tree_scale, bone_rest_head, bone_rest_tail)
    i, j, n, depth, same = i[~touch], j[~touch], n[~touch], depth[~touch], same[~touch]
    bone_contact_pairs[:count] = np.bincount(i[(i < j) & ~same], minlength=count)[:count]
    share = np.where(same, (r[j] / (r[i] + r[j])).astype(f32), f32(0.5))
    push = ((share * depth + f32(CONTACT_MARGIN))[:, None] * n).astype(f32)
    quantum = np.rint(push * f32(CONTACT_QUANTUM)).astype(np.float64)  # integers: sums exact below 2^53
    total = np.stack([np.bincount(i, quantum[:, k], minlength=count)[:count] for k in range(3)], axis=1)
    _rows(bone_contact_push, 3)[:count] = (total.astype(f32) * f32(1.0 / CONTACT_QUANTUM)).astype(f32)


def _joint_neighbours(a, b, tree, tree_bone_start, tree_template_bone_start, template_bone_parent):
    """Whether bones a and b of tree ``tree`` meet at a joint (one is the other's parent)."""
    base = np.asarray(tree_bone_start)[tree]
    first = np.asarray(tree_template_bone_start)[tree]
    parent = np.asarray(template_bone_parent)
    pa, pb = parent[first + a - base], parent[first + b - base]
    return ((pa >= 0) & (base + pa == b)) | ((pb >= 0) & (base + pb == a))


def leaf_vertex_deepest(x, rest, tree, own, inv_edge, tree_bone_start, tree_template_bone_start, template_bone_parent,
                         bone_tree, template_bone_radius, tree_scale, bone_rest_head, bone_rest_tail, bone_capsule, contact_grid_lo,
                         contact_grid_dims, contact_cell_start, contact_cell_entry):
    """Per vertex (n,): the depth of the deepest capsule it lies in by the leaves' rules (0: none),
    its normal (n,3) and the capsule (-1: none)."""
    cells = _grid_index(_grid_cell(x, contact_grid_lo, inv_edge, contact_grid_dims), contact_grid_dims)
    v, j = _cell_candidates(cells, contact_cell_start, contact_cell_entry)
    keep = j != own[v]
    v, j = v[keep], j[keep]
    same = np.flatnonzero(np.asarray(bone_tree)[j] == tree[v])
    keep = np.ones(len(j), bool)  # a leaf at a joint lies on both of its bones
    keep[same] = ~_joint_neighbours(j[same], own[v][same], tree[v][same], tree_bone_start, tree_template_bone_start,
                                    template_bone_parent)
    v, j = v[keep], j[keep]
    head, tail, r = _capsules(bone_capsule)
    n, distance = _away(x[v], _closest_on_segment(x[v], head[j], tail[j]))
    depth = (r[j] - distance).astype(f32)
    same = np.asarray(bone_tree)[j] == tree[v]
    _, tj = _tree_local(j, bone_tree, tree_bone_start, tree_template_bone_start)
    r_rest = np.asarray(template_bone_radius, f32)[tj] * np.asarray(tree_scale, f32)[tree[v]]
    _, at_rest = _away(rest[v], _closest_on_segment(rest[v], _rows(bone_rest_head, 3)[j].astype(f32),
                                                   _rows(bone_rest_tail, 3)[j].astype(f32)))
    keep = (depth > 0) & ~(same & (at_rest < r_rest))
    best, best_n, pick = _deepest(v[keep], depth[keep], n[keep], len(x))
    capsule = np.full(len(x), -1)
    capsule[pick >= 0] = j[keep][pick[pick >= 0]]
    return best, best_n, capsule


def _near(x, j, bone_capsule):
    head, tail, r = _capsules(bone_capsule)
    d = x - _closest_on_segment(x, head[j], tail[j])
    return np.sqrt(_dot(d, d)) < r[j] + f32(CONTACT_MARGIN)


def _hinge_turn(x, p, u, angle):
    d = (x - p).astype(f32)
    c, s = np.cos(angle).astype(f32)[:, None], np.sin(angle).astype(f32)[:, None]
    return (p + c * d + s * np.cross(u, d) + ((f32(1) - c) * _dot(u, d)[:, None]) * u).astype(f32)


def _leaf_exit_turn(x, leaf, on_petiole, p, u, sign, cap, count, bone_capsule):
    """Per leaf (count,): the least turn about its hinge, the way ``sign``, that takes every one of
    its vertices off the petiole row (rows of x, leaf ids ``leaf``) out of capsule ``cap``: the
    first of CONTACT_TURN_SAMPLES angles up to pi/2 at which it is out, bisected against the one
    before; -1 where none is (kernels/contacts.cl, leaf_exit_turn)."""
    def out_at(angle):
        turned = _hinge_turn(x, p[leaf], u[leaf], (sign[leaf] * angle[leaf]).astype(f32))
        inside = _near(turned, cap[leaf], bone_capsule) & ~on_petiole
        out = np.ones(count, bool)
        out[leaf[inside]] = False
        return out
    lo, hi = np.zeros(count, f32), np.full(count, -1.0, f32)
    for k in range(1, CONTACT_TURN_SAMPLES + 1):
        t = np.full(count, f32(k) * (f32(np.pi / 2) / f32(CONTACT_TURN_SAMPLES)), f32)
        pending, ok = hi < 0, out_at(t)
        hi = np.where(pending & ok, t, hi)
        lo = np.where(pending & ~ok, t, lo)
    found = hi >= 0
    for _ in range(CONTACT_BISECTIONS):
        mid = (f32(0.5) * (lo + hi)).astype(f32)
        ok = out_at(mid)
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    return np.where(found, hi, f32(-1)).astype(f32)


def contacts_shift(count, bone_contact_push, bone_capsule):
    capsule = _rows(bone_capsule, 8)
    push = _rows(bone_contact_push, 3)[:count].astype(f32)
    capsule[:count, 0:3] = (capsule[:count, 0:3] + push).astype(f32)
    capsule[:count, 4:7] = (capsule[:count, 4:7] + push).astype(f32)


def contacts_leaves(count, contact_inv_edge, leaf_tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                    template_leaf_vertex_petiole, template_leaf_bone, tree_leaf_vertex_start, tree_template_leaf_vertex_start,
                    tree_bone_start, tree_template_bone_start, template_bone_parent, bone_tree, template_bone_radius,
                    tree_scale, bone_rest_head, bone_rest_tail, bone_capsule, contact_grid_lo, contact_grid_dims,
                    contact_cell_start, contact_cell_entry, bone_contact_push, leaf_vertex_rest, leaf_vertex_pos,
                    leaf_vertex_contact_pos, leaf_vertex_contact):
    tree, tl = _tree_local(np.arange(count), leaf_tree, tree_leaf_start, tree_template_leaf_start)
    start = np.asarray(template_leaf_vertex_start)
    own = np.asarray(tree_bone_start)[tree] + np.asarray(template_leaf_bone)[tl]
    offset = np.asarray(tree_leaf_vertex_start)[tree] - np.asarray(tree_template_leaf_vertex_start)[tree]
    size = start[tl + 1] - start[tl]
    leaf = np.repeat(np.arange(count), size)
    vertex = np.repeat(offset + start[tl], size) + np.arange(size.sum()) - np.repeat(np.cumsum(size) - size, size)
    x = (_rows(leaf_vertex_pos, 3)[vertex].astype(f32) + _rows(bone_contact_push, 3).astype(f32)[own][leaf]).astype(f32)
    rest = _rows(leaf_vertex_rest, 3)[vertex].astype(f32)
    # the hinge: the line through each leaf's first and last petiole-row vertices
    petiole = np.flatnonzero(np.asarray(template_leaf_vertex_petiole)[vertex - offset[leaf]] != 0)
    has = np.zeros(count, bool)
    has[leaf[petiole]] = True
    a_at, b_at = np.zeros(count, np.int64), np.zeros(count, np.int64)
    b_at[leaf[petiole]] = petiole                   # the last one written wins: the last
    a_at[leaf[petiole[::-1]]] = petiole[::-1]       # and, reversed, the first
    p = np.where(has[:, None], x[a_at], f32(0)).astype(f32)
    along = np.where(has[:, None], x[b_at] - p, f32(0)).astype(f32)
    length = np.sqrt(_dot(along, along)).astype(f32)
    u = np.where(length[:, None] > f32(1e-6), along / np.where(length > 0, length, f32(1))[:, None], f32(0)).astype(f32)
    out = x.copy()
    rules = (tree_bone_start, tree_template_bone_start, template_bone_parent, bone_tree, template_bone_radius, tree_scale,
             bone_rest_head, bone_rest_tail, bone_capsule, contact_grid_lo, contact_grid_dims, contact_cell_start,
             contact_cell_entry)
    on_petiole = np.zeros(len(vertex), bool)
    on_petiole[petiole] = True
    # vertices of the leaves still in contact (a leaf out of every capsule, or that no turn frees, stays put)
    active = np.ones(len(vertex), bool)
    for round in range(CONTACT_ROUNDS):
        at = np.flatnonzero(active)
        depth, n, capsule = leaf_vertex_deepest(out[at], rest[at], tree[leaf[at]], own[leaf[at]], contact_inv_edge, *rules)
        if round == 0:
            leaf_vertex_contact[vertex] = depth > 0
        hit = np.flatnonzero((depth > 0) & ~on_petiole[at])  # the hinge cannot move the petiole row
        best, best_n, pick = _deepest(leaf[at][hit], depth[hit], n[hit], count)
        touched = np.flatnonzero(best > 0)
        if not len(touched):
            break
        cap, deepest = np.full(count, -1), np.zeros(count, np.int64)
        cap[touched], deepest[touched] = capsule[hit[pick[touched]]], at[hit[pick[touched]]]
        lever = np.cross(u[touched], out[deepest[touched]] - p[touched]).astype(f32)
        toward = np.zeros(count, f32)
        toward[touched] = np.where(_dot(lever, best_n[touched]) >= 0, f32(1), f32(-1))
        lever_ok = np.zeros(count, bool)
        lever_ok[touched] = np.sqrt(_dot(lever, lever)) > f32(1e-6)
        moving = np.flatnonzero(np.isin(leaf, touched))
        lm = leaf[moving]
        turn, sign = np.full(count, -1.0, f32), toward.copy()
        for way in (f32(1), f32(-1)):  # the way the contact pushes, else the other way round
            trying = np.flatnonzero(lever_ok[lm] & (turn[lm] <= 0))
            if not len(trying):
                break
            lt = lm[trying]
            leaves_trying = np.unique(lt)
            sign[leaves_trying] = way * toward[leaves_trying]
            t = _leaf_exit_turn(out[moving[trying]], lt, on_petiole[moving[trying]], p, u, sign, cap, count, bone_capsule)
            turn[leaves_trying] = t[leaves_trying]
        turned = turn[lm] > 0
        out[moving[turned]] = _hinge_turn(out[moving[turned]], p[lm[turned]], u[lm[turned]],
                                          (sign[lm[turned]] * turn[lm[turned]]).astype(f32))
        active = np.zeros(len(vertex), bool)
        active[moving[turned]] = True  # a leaf no turn frees stays as it is
    _rows(leaf_vertex_contact_pos, 3)[vertex] = out


def contacts_skin(count, branch_vertex_tree, tree_branch_vertex_start, tree_template_branch_vertex_start, tree_bone_start,
                  template_branch_vertex_bones, template_branch_vertex_weights, bone_contact_push, branch_vertex_pos,
                  branch_vertex_contact_pos):
    tree, t = _tree_local(np.arange(count), branch_vertex_tree, tree_branch_vertex_start, tree_template_branch_vertex_start)
    bones = np.asarray(tree_bone_start)[tree][:, None] + _rows(template_branch_vertex_bones, SKIN_BONES)[t]
    weights = _rows(template_branch_vertex_weights, SKIN_BONES)[t].astype(f32)
    push = np.zeros((count, 3), f32)
    for k in range(SKIN_BONES):
        used = weights[:, k] != 0
        push[used] += weights[used, k, None] * _rows(bone_contact_push, 3).astype(f32)[bones[used, k]]
    _rows(branch_vertex_contact_pos, 3)[:count] = _rows(branch_vertex_pos, 3)[:count] + push
