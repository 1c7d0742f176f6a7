/* Stage "bench": a streaming copy that measures the device's memory bandwidth, so that
 * `clsway bench` can say what fraction of it each stage reaches (measured in the same run).
 *
 * Buffers (n float4 elements):
 *   bench_src  (n,4)  float32  in
 *   bench_dst  (n,4)  float32  out: a copy of bench_src
 */
#include "common.h"

__kernel void bench_copy(const int count, __global const float4 *bench_src, __global float4 *bench_dst)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    bench_dst[i] = bench_src[i];
}
