"""Reference for kernels/wind.cl (same arguments; in/out buffers are returned updated, as copies)."""
from __future__ import annotations

import numpy as np

from .philox import philox4x32

WIND_KEY = 0x77696E64
f32 = np.float32


def _normalize(v):
    v = np.asarray(v, f32)
    return (v / np.sqrt((v * v).sum(-1, keepdims=True, dtype=f32))).astype(f32)


def path_tangent_at(s, w, path_start, path_spacing, path_tangent):
    first, last = int(path_start[w]), int(path_start[w + 1]) - 1
    u = f32(max(f32(s), f32(0))) / f32(path_spacing[w])
    i = min(int(u), last - first - 1)
    t = min(f32(u - f32(i)), f32(1))
    a, b = np.asarray(path_tangent[first + i], f32), np.asarray(path_tangent[first + i + 1], f32)
    return _normalize(a + t * (b - a))


def frame_around(axis):
    helper = np.array([0, 1, 0], f32) if abs(axis[1]) < 0.999 else np.array([1, 0, 0], f32)
    n1 = _normalize(np.cross(helper, axis))
    return n1, np.cross(axis, n1).astype(f32)


def uniform01(word):
    return f32(int(word) >> 8) * f32(2.0 ** -24)


def cone_local(a, b, cos_cone):
    c = f32(1) - uniform01(a) * (f32(1) - f32(cos_cone))
    s = np.sqrt(max(f32(1) - c * c, f32(0)), dtype=f32)
    phi = f32(6.283185307179586) * uniform01(b)
    return np.array([s * np.cos(phi), s * np.sin(phi), c], f32)


def world_dir(slot, w, follow, path_start, path_spacing, path_tangent, wind_dir, wind_arc):
    d = np.asarray(wind_dir[slot], f32)
    if not follow:
        return d
    t = path_tangent_at(wind_arc[slot], w, path_start, path_spacing, path_tangent)
    n1, n2 = frame_around(t)
    return (d[0] * n1 + d[1] * n2 + d[2] * t).astype(f32)


def wind_emit(count, seed, segment, serial_base, step, slot_base, parent_base, children, parent_birth, dt, speed,
              speed_jitter, cos_cone, width, segment_wind, segment_stage, segment_decay, segment_follow, path_start,
              path_spacing, path_pos, path_tangent, wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc, wind_unborn):
    birth, pos, dirs = np.array(wind_birth), np.array(wind_pos, f32), np.array(wind_dir, f32)
    speed0, arc, unborn = np.array(wind_speed0, f32), np.array(wind_arc, f32), np.array(wind_unborn)
    w, stage = int(segment_wind[segment]), int(segment_stage[segment])
    serial = (serial_base + np.arange(count)).astype(np.uint32)
    zeros = np.zeros(count, np.uint32)
    ctr = lambda stream: np.stack([serial, np.full(count, segment, np.uint32), zeros + stream, zeros], 1)
    r0, r1 = philox4x32(ctr(0), (seed, WIND_KEY)), philox4x32(ctr(1), (seed, WIND_KEY))
    for j in range(count):
        slot = slot_base + j
        if birth[slot] >= 0:
            unborn[2 * segment] += 1
            continue
        local = cone_local(r0[j, 0], r0[j, 1], cos_cone)
        if stage == 0:
            t = np.asarray(path_tangent[path_start[w]], f32)
            n1, n2 = frame_around(t)
            r = f32(0.5) * f32(width) * np.sqrt(uniform01(r0[j, 3]), dtype=f32)
            psi = f32(6.283185307179586) * uniform01(r1[j, 0])
            pos[slot] = np.asarray(path_pos[path_start[w]], f32) + r * np.cos(psi) * n1 + r * np.sin(psi) * n2
            dirs[slot] = local
            speed0[slot] = f32(speed) + f32(speed_jitter) * uniform01(r0[j, 2])
            arc[slot] = 0
        else:
            parent = parent_base + j // children
            if birth[parent] != parent_birth:
                unborn[2 * segment + 1] += 1
                continue
            follow = segment_follow[segment]
            axis = dirs[parent] if follow else world_dir(parent, w, segment_follow[segment - 1], path_start,
                                                          path_spacing, path_tangent, dirs, arc)
            n1, n2 = frame_around(axis)
            pos[slot] = pos[parent]
            dirs[slot] = local[0] * n1 + local[1] * n2 + local[2] * axis
            age = f32(step - parent_birth) * f32(dt)
            speed0[slot] = max(f32(speed0[parent]) - f32(segment_decay[segment - 1]) * age, f32(0))
            arc[slot] = arc[parent]
        birth[slot] = step
    return birth, pos, dirs, speed0, arc, unborn


def wind_advance(count, step, dt, segment_wind, segment_decay, segment_life, segment_follow, slot_segment, path_start,
                 path_spacing, path_tangent, wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc):
    birth, pos, arc = np.array(wind_birth), np.array(wind_pos, f32), np.array(wind_arc, f32)
    vel = np.zeros((count, 3), f32)
    for i in range(count):
        if birth[i] < 0:
            continue
        seg = slot_segment[i]
        age = step - birth[i]
        speed = f32(wind_speed0[i]) - f32(segment_decay[seg]) * (f32(age) * f32(dt))
        if age >= segment_life[seg] or speed <= 0:
            birth[i] = -1
            continue
        follow = segment_follow[seg]
        d = world_dir(i, segment_wind[seg], follow, path_start, path_spacing, path_tangent, wind_dir, wind_arc)
        vel[i] = speed * d
        pos[i] = pos[i] + f32(dt) * vel[i]
        if follow:
            arc[i] += f32(dt) * speed * f32(wind_dir[i][2])
    return birth, pos, arc, vel
