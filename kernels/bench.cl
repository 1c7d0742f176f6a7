/* Stage "bench": a streaming copy that measures the device's memory bandwidth, so that
 * `clsway bench` can say what fraction of it each stage reaches (measured in the same run).
 *
 * Buffers (n float4 elements):
 *   src  (n,4)  float32  in
 *   dst  (n,4)  float32  out: a copy of src
 */
#include "common.h"

__kernel void bench_copy(const int count, __global const float4 *src, __global float4 *dst)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    dst[i] = src[i];
}
