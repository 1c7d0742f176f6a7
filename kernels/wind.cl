/* Stage "wind": wind particles (paper section 4) born at a path's start, split in stages, advanced,
 * aged and killed. They are never deflected by trees.
 *
 * The pool is one array of slots cut into segments, one per (wind, stage). Every particle of a
 * stage lives equally long, so a segment is a ring of batches: batch b of a stage (its b-th
 * frame of births) lives in batch slot b mod (the segment's batches). A child's slot follows from
 * its parent's, so births and splits need no atomics and are deterministic; a birth that finds
 * its slot still alive is dropped and counted (that only happens with a user-set capacity).
 *
 * A particle of a following segment keeps a fixed direction in the path's local frame
 * (N1, N2, T) at its arc length, and advances that arc length by speed * dir.T * dt, so a curved
 * path curves the wind; past the path's end the frame is the end's and the wind flies on
 * straight. Improved fidelity: every stage follows (later stages flying straight leave a curved
 * path's wind); paper fidelity: stage 1 follows, later stages fly straight in world space from
 * where they split.
 *
 * Buffers (N slots, S segments, W winds (paths), M path table entries over all winds):
 *   segment_path        (S,)    int32    wind of each segment
 *   segment_stage       (S,)    int32    stage of each segment, 0 = stage 1
 *   segment_decay       (S,)    float32  linear speed loss (m/s^2)
 *   segment_life        (S,)    int32    lifetime (steps)
 *   segment_follow      (S,)    int32    1: directions in the path frame; 0: in world space
 *   wind_segment        (N,)    int32    segment of each slot
 *   path_start          (W+1,)  int32    first table entry of each wind's path
 *   path_spacing        (W,)    float32  arc length between table entries (m)
 *   path_pos            (M,3)   float32  path positions every path_spacing (m)
 *   path_tangent        (M,3)   float32  unit tangents there
 *   wind_birth          (N,)    int32    in/out: birth step (steps), -1 for a dead or unborn slot
 *   wind_pos            (N,3)   float32  in/out: position (m)
 *   wind_dir            (N,3)   float32  in/out: unit direction (path frame at wind_arc, or world)
 *   wind_speed0         (N,)    float32  in/out: speed at birth (m/s)
 *   wind_arc            (N,)    float32  in/out: arc length along the path (m)
 *   wind_gust           (N,)    float32  in/out: the gust factor at birth (1: the steady wind; children inherit it):
 *                                        multiplies the particle's push, not its speed (collide.cl)
 *   wind_vel            (N,3)   float32  out: velocity this step (m/s), 0 when dead
 *   segment_unborn      (S,2)   int32    in/out: per segment (particles), births dropped because the slot was
 *                                        alive [s,0], and splits whose parent was gone [s,1]
 * Scalars: seed; wind_step (the wind's own step count, which starts before the simulation's by
 *          the warm-up); dt (s); emit_*: one batch of births (see wind_emit).
 * Random numbers: Philox4x32-10 keyed (seed, WIND_KEY), counter (birth serial, segment, 0|1, 0).
 */
#include "common.h"
#include <pyopencl-random123/philox.cl>

/* Unit tangent of wind w's path at arc length s (linear in the table, clamped at the ends). */
inline float3 path_tangent_at(float s, int w, __global const int *path_start, __global const float *path_spacing,
                              __global const float *path_tangent)
{
    const int first = path_start[w];
    const int last = path_start[w + 1] - 1;
    const float u = CLSWAY_FMAX(s, 0.0f) / path_spacing[w];
    const int i = least((int)u, last - first - 1);
    const float t = CLSWAY_FMIN(u - (float)i, 1.0f);
    const float3 a = load3(first + i, path_tangent);
    const float3 b = load3(first + i + 1, path_tangent);
    return unit3(a + t * (b - a));
}

/* Right-handed frame (N1, N2, axis) around a unit axis, continuous for every non-vertical axis. */
inline void frame_around(float3 axis, float3 *n1, float3 *n2)
{
    const float3 helper = magnitude(axis.y) < 0.999f ? (float3)(0.0f, 1.0f, 0.0f) : (float3)(1.0f, 0.0f, 0.0f);
    *n1 = unit3(cross3(helper, axis));
    *n2 = cross3(axis, *n1);
}

inline float uniform01(uint word)
{
    return (float)(word >> 8) * 0x1.0p-24f;
}

/* A random unit direction within the cone of half-angle acos(cos_cone) around the local z axis. */
inline float3 cone_local(uint a, uint b, float cos_cone)
{
    const float c = 1.0f - uniform01(a) * (1.0f - cos_cone);
    const float s = root(CLSWAY_FMAX(1.0f - c * c, 0.0f));
    const float phi = 6.283185307179586f * uniform01(b);
    return (float3)(s * cos(phi), s * sin(phi), c);
}

/* World direction of a slot: stored as is (follow 0), or its path-frame direction in the frame
 * at its arc length (follow 1). */
inline float3 world_dir(int slot, int w, int follow, __global const int *path_start, __global const float *path_spacing,
                        __global const float *path_tangent, __global const float *wind_dir, __global const float *wind_arc)
{
    const float3 d = load3(slot, wind_dir);
    if (!follow) return d;
    const float3 t = path_tangent_at(wind_arc[slot], w, path_start, path_spacing, path_tangent);
    float3 n1, n2;
    frame_around(t, &n1, &n2);
    return d.x * n1 + d.y * n2 + d.z * t;
}

/* One batch of births of one segment: count = births of the batch. Stage 1 is born on a disc of
 * diameter `width` across the path's start; later stages split off parent parent_base + j/children
 * (which must have been born at step parent_birth), at its position, arc length and current speed,
 * its path-frame direction turned by the stage's cone. */
__kernel void wind_emit(const int count,
                        const uint seed,
                        const int emit_segment,
                        const uint emit_serial_base,
                        const int wind_step,
                        const int emit_slot_base,
                        const int emit_parent_base,
                        const int emit_children,
                        const int emit_parent_birth,
                        const float dt,
                        const float emit_speed,
                        const float emit_speed_jitter,
                        const float emit_gust,
                        const float emit_cos_cone,
                        const float emit_width,
                        __global const int *segment_path,
                        __global const int *segment_stage,
                        __global const float *segment_decay,
                        __global const int *segment_follow,
                        __global const int *path_start,
                        __global const float *path_spacing,
                        __global const float *path_pos,
                        __global const float *path_tangent,
                        __global int *wind_birth,
                        __global float *wind_pos,
                        __global float *wind_dir,
                        __global float *wind_speed0,
                        __global float *wind_arc,
                        __global float *wind_gust,
                        __global int *segment_unborn)
{
    const int j = get_global_id(0);
    if (j >= count) return;
    const int slot = emit_slot_base + j;
    const int w = segment_path[emit_segment];
    const int stage = segment_stage[emit_segment];
    if (wind_birth[slot] >= 0) {
        atomic_inc(&segment_unborn[2 * emit_segment]);
        return;
    }
    philox4x32_key_t key = {{seed, WIND_KEY}};
    philox4x32_ctr_t c0 = {{emit_serial_base + (uint)j, (uint)emit_segment, 0u, 0u}};
    philox4x32_ctr_t c1 = {{emit_serial_base + (uint)j, (uint)emit_segment, 1u, 0u}};
    const philox4x32_ctr_t r0 = philox4x32(c0, key);
    const philox4x32_ctr_t r1 = philox4x32(c1, key);
    const float3 turn = cone_local(r0.v[0], r0.v[1], emit_cos_cone);
    if (stage == 0) {
        const float3 t = load3(path_start[w], path_tangent);
        float3 n1, n2;
        frame_around(t, &n1, &n2);
        const float r = 0.5f * emit_width * root(uniform01(r0.v[3]));
        const float psi = 6.283185307179586f * uniform01(r1.v[0]);
        store3(load3(path_start[w], path_pos) + r * cos(psi) * n1 + r * sin(psi) * n2, slot, wind_pos);
        store3(turn, slot, wind_dir);
        wind_speed0[slot] = emit_speed + emit_speed_jitter * uniform01(r0.v[2]);
        wind_arc[slot] = 0.0f;
        wind_gust[slot] = emit_gust;
    } else {
        const int parent = emit_parent_base + j / emit_children;
        if (wind_birth[parent] != emit_parent_birth) {
            atomic_inc(&segment_unborn[2 * emit_segment + 1]);
            return;
        }
        /* turned about the parent's direction, in the child's own frame kind */
        const int follow = segment_follow[emit_segment];
        const float3 axis = follow ? load3(parent, wind_dir)
                                   : world_dir(parent, w, segment_follow[emit_segment - 1], path_start, path_spacing,
                                               path_tangent, wind_dir, wind_arc);
        float3 n1, n2;
        frame_around(axis, &n1, &n2);
        store3(load3(parent, wind_pos), slot, wind_pos);
        store3(turn.x * n1 + turn.y * n2 + turn.z * axis, slot, wind_dir);
        const float age = (float)(wind_step - emit_parent_birth) * dt;
        wind_speed0[slot] = CLSWAY_FMAX(wind_speed0[parent] - segment_decay[emit_segment - 1] * age, 0.0f);
        wind_arc[slot] = wind_arc[parent];
        wind_gust[slot] = wind_gust[parent];
    }
    wind_birth[slot] = wind_step;
}

/* Every slot: a particle past its lifetime or out of speed dies; a live one moves one step. */
__kernel void wind_advance(const int count,
                           const int wind_step,
                           const float dt,
                           __global const int *segment_path,
                           __global const float *segment_decay,
                           __global const int *segment_life,
                           __global const int *segment_follow,
                           __global const int *wind_segment,
                           __global const int *path_start,
                           __global const float *path_spacing,
                           __global const float *path_tangent,
                           __global const float *wind_dir,
                           __global const float *wind_speed0,
                           __global int *wind_birth,
                           __global float *wind_pos,
                           __global float *wind_arc,
                           __global float *wind_vel)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int birth = wind_birth[i];
    const int seg = wind_segment[i];
    if (birth < 0) {
        store3((float3)(0.0f), i, wind_vel);
        return;
    }
    const int age = wind_step - birth;
    const float speed = wind_speed0[i] - segment_decay[seg] * ((float)age * dt);
    if (age >= segment_life[seg] || speed <= 0.0f) {
        wind_birth[i] = -1;
        store3((float3)(0.0f), i, wind_vel);
        return;
    }
    const int follow = segment_follow[seg];
    const float3 dir = world_dir(i, segment_path[seg], follow, path_start, path_spacing, path_tangent, wind_dir, wind_arc);
    const float3 vel = speed * dir;
    store3(load3(i, wind_pos) + dt * vel, i, wind_pos);
    if (follow) wind_arc[i] += dt * speed * load3(i, wind_dir).z;
    store3(vel, i, wind_vel);
}
