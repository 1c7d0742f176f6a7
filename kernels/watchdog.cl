/* Stage "watchdog": the per-frame health check (NaN, inf, runaway speed) of a (n,3) float array on
 * the device, so that a frame downloads two numbers per block of rows instead of the array: per
 * block of WATCH_BLOCK rows, the largest squared row norm and the count and first index of the
 * rows holding NaN or inf. One work-item per block; a max and a count do not depend on the order,
 * so every device and work-group size gives the same bits.
 *
 * Buffers (n = watch_rows rows, B = ceil(n / WATCH_BLOCK) blocks, the launch's count):
 *   watch_value        (n,3)  float32  the array checked (m/s for velocities, m for positions)
 *   watch_block_norm2  (B,)   float32  out: largest |row|^2 of the block's finite rows (m^2/s^2 or m^2; 0 if none)
 *   watch_block_bad    (B,2)  int32    out: rows of the block holding NaN/inf; the first of them (rows; -1: none)
 * Scalars: watch_rows n.
 */
#include "common.h"

__kernel void watchdog_scan(const int count,
                            const int watch_rows,
                            __global const float *watch_value,
                            __global float *watch_block_norm2,
                            __global int *watch_block_bad)
{
    const int b = get_global_id(0);
    if (b >= count) return;
    const int lo = b * WATCH_BLOCK;
    const int hi = min(lo + WATCH_BLOCK, watch_rows);
    float largest = 0.0f;
    int bad = 0, first = -1;
    for (int i = lo; i < hi; ++i) {
        const float3 v = load3(i, watch_value);
        const float n2 = v.x * v.x + v.y * v.y + v.z * v.z;
        if (isfinite(v.x) && isfinite(v.y) && isfinite(v.z)) {
            largest = fmax(largest, n2);
        } else {
            if (first < 0) first = i;
            ++bad;
        }
    }
    watch_block_norm2[b] = largest;
    watch_block_bad[2 * b] = bad;
    watch_block_bad[2 * b + 1] = first;
}
