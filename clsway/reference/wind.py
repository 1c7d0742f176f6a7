"""Reference for kernels/wind.cl, vectorised over a launch's slots, in the kernel's float32."""
from __future__ import annotations

import numpy as np

from ..constants import WIND_KEY
from .philox import philox4x32

f32 = np.float32
TAU = f32(6.283185307179586)


def _normalize(v):
    v = np.asarray(v, f32)
    return (v / np.sqrt((v * v).sum(-1, keepdims=True, dtype=f32))).astype(f32)


def path_tangent_at(s, w, path_start, path_spacing, path_tangent):
    """(n,3) unit tangents of winds w (n,) at arc lengths s (n,), as the kernel's table lookup."""
    s, w = np.atleast_1d(np.asarray(s, f32)), np.atleast_1d(np.asarray(w))
    first, last = np.asarray(path_start)[w], np.asarray(path_start)[w + 1] - 1
    u = (np.maximum(s, f32(0)) / np.asarray(path_spacing, f32)[w]).astype(f32)
    i = np.minimum(u.astype(np.int64), last - first - 1)
    t = np.minimum((u - i.astype(f32)).astype(f32), f32(1))
    tangent = np.asarray(path_tangent, f32).reshape(-1, 3)
    a, b = tangent[first + i], tangent[first + i + 1]
    return _normalize(a + t[:, None] * (b - a))


def frame_around(axis):
    """(n1, n2) (n,3): the kernel's right-handed frame around unit axes (n,3)."""
    axis = np.atleast_2d(np.asarray(axis, f32))
    helper = np.where((np.abs(axis[:, 1]) < 0.999)[:, None], np.array([0, 1, 0], f32), np.array([1, 0, 0], f32))
    n1 = _normalize(np.cross(helper, axis))
    return n1, np.cross(axis, n1).astype(f32)


def uniform01(word):
    return (np.asarray(word).astype(np.uint32) >> 8).astype(f32) * f32(2.0 ** -24)


def cone_local(a, b, cos_cone):
    """(n,3) random unit directions within the cone of half-angle acos(cos_cone) about +z."""
    c = f32(1) - uniform01(a) * (f32(1) - f32(cos_cone))
    s = np.sqrt(np.maximum(f32(1) - c * c, f32(0)), dtype=f32)
    phi = TAU * uniform01(b)
    return np.stack([s * np.cos(phi), s * np.sin(phi), c], -1).astype(f32)


def world_dir(slots, w, follow, path_start, path_spacing, path_tangent, wind_dir, wind_arc):
    """(n,3) world directions of slots (n,) of winds w (n,); follow (n,) picks path frame or world."""
    d = np.asarray(wind_dir, f32).reshape(-1, 3)[slots]
    t = path_tangent_at(np.asarray(wind_arc, f32)[slots], w, path_start, path_spacing, path_tangent)
    n1, n2 = frame_around(t)
    framed = (d[:, 0:1] * n1 + d[:, 1:2] * n2 + d[:, 2:3] * t).astype(f32)
    return np.where(np.asarray(follow, bool)[:, None], framed, d)


def wind_emit(count, seed, emit_segment, emit_serial_base, wind_step, emit_slot_base, emit_parent_base, emit_children,
              emit_parent_birth, dt, emit_speed, emit_speed_jitter, emit_gust, emit_cos_cone, emit_width, segment_path,
              segment_stage, segment_decay, segment_follow, path_start, path_spacing, path_pos, path_tangent,
              wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc, wind_gust, segment_unborn):
    seg = int(emit_segment)
    w, stage = int(segment_path[seg]), int(segment_stage[seg])
    j = np.arange(count)
    slot = int(emit_slot_base) + j
    serial = (np.uint64(emit_serial_base) + j.astype(np.uint64)).astype(np.uint32)
    zeros = np.zeros(count, np.uint32)
    ctr = lambda stream: np.stack([serial, np.full(count, seg, np.uint32), zeros + stream, zeros], 1)
    r0, r1 = philox4x32(ctr(0), (seed, WIND_KEY)), philox4x32(ctr(1), (seed, WIND_KEY))
    unborn = segment_unborn.reshape(-1, 2)
    free = wind_birth[slot] < 0
    unborn[seg, 0] += int((~free).sum())
    local = cone_local(r0[:, 0], r0[:, 1], emit_cos_cone)
    pos, dirs = wind_pos.reshape(-1, 3), wind_dir.reshape(-1, 3)
    if stage == 0:
        first = int(path_start[w])
        t = np.asarray(path_tangent, f32).reshape(-1, 3)[first]
        n1, n2 = frame_around(t)
        r = (f32(0.5) * f32(emit_width) * np.sqrt(uniform01(r0[:, 3]), dtype=f32)).astype(f32)
        psi = TAU * uniform01(r1[:, 0])
        start = np.asarray(path_pos, f32).reshape(-1, 3)[first]
        born = slot[free]
        pos[born] = (start + (r * np.cos(psi))[:, None] * n1 + (r * np.sin(psi))[:, None] * n2)[free]
        dirs[born] = local[free]
        wind_speed0[born] = (f32(emit_speed) + f32(emit_speed_jitter) * uniform01(r0[:, 2]))[free]
        wind_arc[born] = 0
        wind_gust[born] = f32(emit_gust)
    else:
        parent = int(emit_parent_base) + j // int(emit_children)
        alive = np.asarray(wind_birth)[parent] == int(emit_parent_birth)
        unborn[seg, 1] += int((free & ~alive).sum())
        free &= alive
        slot, parent, local = slot[free], parent[free], local[free]
        follow = int(segment_follow[seg])
        if follow:
            axis = dirs[parent].astype(f32)
        else:
            axis = world_dir(parent, np.full(len(parent), w), np.full(len(parent), int(segment_follow[seg - 1])),
                             path_start, path_spacing, path_tangent, dirs, wind_arc)
        n1, n2 = frame_around(axis)
        age = f32(int(wind_step) - int(emit_parent_birth)) * f32(dt)
        new_speed = np.maximum(np.asarray(wind_speed0, f32)[parent] - f32(segment_decay[seg - 1]) * age, f32(0))
        pos[slot] = pos[parent]
        dirs[slot] = local[:, 0:1] * n1 + local[:, 1:2] * n2 + local[:, 2:3] * axis
        wind_speed0[slot] = new_speed
        wind_arc[slot] = np.asarray(wind_arc)[parent]
        wind_gust[slot] = np.asarray(wind_gust)[parent]
        born = slot
    wind_birth[born] = int(wind_step)


def wind_advance(count, wind_step, dt, segment_path, segment_decay, segment_life, segment_follow, wind_segment,
                 path_start, path_spacing, path_tangent, wind_dir, wind_speed0, wind_birth, wind_pos, wind_arc, wind_vel):
    birth = np.asarray(wind_birth)[:count]
    seg = np.asarray(wind_segment)[:count]
    vel = wind_vel.reshape(-1, 3)
    vel[:count] = 0
    live = np.flatnonzero(birth >= 0)
    age = int(wind_step) - birth[live]
    speed = (np.asarray(wind_speed0, f32)[live] - np.asarray(segment_decay, f32)[seg[live]] * (age.astype(f32) * f32(dt))).astype(f32)
    dies = (age >= np.asarray(segment_life)[seg[live]]) | (speed <= 0)
    wind_birth[live[dies]] = -1
    live, speed = live[~dies], speed[~dies]
    follow = np.asarray(segment_follow)[seg[live]]
    d = world_dir(live, np.asarray(segment_path)[seg[live]], follow, path_start, path_spacing, path_tangent, wind_dir,
                  wind_arc)
    v = (speed[:, None] * d).astype(f32)
    pos = wind_pos.reshape(-1, 3)
    pos[live] = pos[live] + f32(dt) * v
    along = np.asarray(wind_dir, f32).reshape(-1, 3)[live, 2]
    moved = follow.astype(bool)
    wind_arc[live[moved]] = (np.asarray(wind_arc, f32)[live[moved]] + f32(dt) * speed[moved] * along[moved]).astype(f32)
    vel[live] = v
