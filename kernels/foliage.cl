/* Stage "foliage": the rendered leaves of one frame, at render time (render/foliage.py): each
 * simulated leaf drawn as `copies` leaves, the leaf itself grown about its petiole and copies turned,
 * scaled and moved in the leaf's own frame, with far copies shrunk away (level of detail). One
 * work-item per simulated leaf: it reads its vertices once and writes every copy of them.
 *
 * Buffers (L leaves, N simulated leaf vertices, K copies besides the leaf itself, C = K + 1):
 *   foliage_leaf_start     (L+1,)  int32   first entry of each leaf in foliage_vertex_order
 *   foliage_vertex_order   (N,)    int32   the leaf vertices, leaf after leaf
 *   foliage_vertex_mid     (N,)    int32   the vertex the outline draws it towards (itself: none)
 *   foliage_vertex_keep    (N,)    float32 share of its distance from that vertex it keeps
 *   foliage_vertex_weight  (N,)    float32 its share of its leaf's anchor (petiole vertices)
 *   foliage_leaf_tip, foliage_leaf_side (L,) int32 vertices that span the leaf's frame
 *   foliage_leaf_size      (L,)    float32 drawn against simulated size, about the petiole
 *   foliage_leaf_length    (L,)    float32 anchor to tip as drawn (m)
 *   foliage_copy_turn      (K,L,9) float32 row-major turn times scale of each copy, leaf frame
 *   foliage_copy_offset    (K,L,3) float32 each copy's move in the leaf frame (m)
 *   foliage_copy_area      (K,L)   float32 each copy's scale squared
 *   foliage_simulated_pos  (N,3)   float32 the frame's simulated leaf vertices (m)
 *   foliage_pos            (C*N,3) float32 out: copy c of vertex v at row c*N + v, NaN where
 *                                  the level of detail shrank the copy away (m)
 */
#include "common.h"

inline float foliage_lod_size(const float pixels, const float lod_pixels, const int k, const int K)
{
    /* copy k (1..K) fades from start down to start / 2 pixels; the last copy starts at 2x */
    const float start = lod_pixels * (1.0f + (float)k / (float)K);
    const float t = clamp(log2(pixels / (0.5f * start)), 0.0f, 1.0f);
    return t * t * (3.0f - 2.0f * t);
}

__kernel void foliage_place(const int count,
                            const int copies,
                            const int vertex_count,
                            const float camera_x, const float camera_y, const float camera_z,
                            const float focal_px,
                            const float lod_pixels,
                            __global const int *foliage_leaf_start,
                            __global const int *foliage_vertex_order,
                            __global const int *foliage_vertex_mid,
                            __global const float *foliage_vertex_keep,
                            __global const float *foliage_vertex_weight,
                            __global const int *foliage_leaf_tip,
                            __global const int *foliage_leaf_side,
                            __global const float *foliage_leaf_size,
                            __global const float *foliage_leaf_length,
                            __global const float *foliage_copy_turn,
                            __global const float *foliage_copy_offset,
                            __global const float *foliage_copy_area,
                            __global const float *foliage_simulated_pos,
                            __global float *foliage_pos)
{
    const int l = get_global_id(0);
    if (l >= count) return;
    const int first = foliage_leaf_start[l], last = foliage_leaf_start[l + 1], K = copies - 1;
    float3 a = (float3)(0.0f);
    for (int j = first; j < last; ++j) {
        const int v = foliage_vertex_order[j];
        a += foliage_vertex_weight[v] * load3(v, foliage_simulated_pos);
    }
    /* level of detail: the copies' sizes, and the growth of what remains that keeps the area */
    const float3 d = a - (float3)(camera_x, camera_y, camera_z);
    const float pixels = foliage_leaf_length[l] * focal_px / fmax(length(d), 1e-6f);
    const int lod = lod_pixels > 0.0f;
    float full = 1.0f, kept = 1.0f;
    for (int k = 0; k < K; ++k) {
        const float area = foliage_copy_area[k * count + l];
        const float s = lod ? foliage_lod_size(pixels, lod_pixels, k + 1, K) : 1.0f;
        full += area;
        kept += area * s * s;
    }
    const float grow = foliage_leaf_size[l] * sqrt(full / kept);
    /* the leaf's frame this frame: tip t, width w, normal n */
    float3 t = load3(foliage_leaf_tip[l], foliage_simulated_pos) - a;
    t = t / fmax(length(t), 1e-12f);
    float3 n = cross(t, load3(foliage_leaf_side[l], foliage_simulated_pos) - a);
    n = n / fmax(length(n), 1e-12f);
    const float3 w = cross(n, t);
    for (int j = first; j < last; ++j) {
        const int v = foliage_vertex_order[j];
        const int m = foliage_vertex_mid[v];
        const float3 mid = load3(m, foliage_simulated_pos);
        const float3 arm = mid + foliage_vertex_keep[v] * (load3(v, foliage_simulated_pos) - mid) - a;
        store3(a + grow * arm, v, foliage_pos);
        const float3 lf = (float3)(dot(t, arm), dot(w, arm), dot(n, arm));
        for (int k = 0; k < K; ++k) {
            const size_t row = (size_t)(k + 1) * vertex_count + v;
            const float s = lod ? foliage_lod_size(pixels, lod_pixels, k + 1, K) : 1.0f;
            if (s == 0.0f) {
                store3((float3)(NAN), row, foliage_pos);  /* gone: Embree leaves it out of the BVH */
                continue;
            }
            __global const float *M = foliage_copy_turn + 9 * ((size_t)k * count + l);
            const float3 o = load3((size_t)k * count + l, foliage_copy_offset);
            const float3 q = s * grow * (float3)(M[0] * lf.x + M[1] * lf.y + M[2] * lf.z,
                                                 M[3] * lf.x + M[4] * lf.y + M[5] * lf.z,
                                                 M[6] * lf.x + M[7] * lf.y + M[8] * lf.z) + o;
            store3(a + t * q.x + w * q.y + n * q.z, row, foliage_pos);
        }
    }
}
