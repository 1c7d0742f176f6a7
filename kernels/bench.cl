/* Stage "bench": a streaming copy that measures the device's memory bandwidth, and a chain of
 * fused multiply-adds that measures its arithmetic peak, so that `clsway bench` can say what
 * fraction of the nearer floor each stage reaches (both measured in the same run).
 *
 * Buffers (n float4 elements; m work-items of the FMA loop):
 *   bench_src  (n,4)   float32  in
 *   bench_dst  (n,4)   float32  out: a copy of bench_src
 *   bench_fma_out (m,16) float32  out: the FMA chains' sums (written so that they are computed)
 * Scalars: bench_fma_rounds (iterations of the FMA loop; each is 8 independent float16
 *          multiply-adds: enough chains to hide the latency on a CPU's vector units).
 * The chains are a * b + c unfused (FP_CONTRACT is off in common.h, as for every kernel that
 * matches a NumPy reference bit for bit), so the peak is the one those kernels can reach; fma()
 * itself is a library call on PoCL where the built-ins do not inline (common.h), 1.8 GFLOP/s.
 */
#include "common.h"

__kernel void bench_copy(const int count, __global const float4 *bench_src, __global float4 *bench_dst)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    bench_dst[i] = bench_src[i];
}

__kernel void bench_fma(const int count, const int bench_fma_rounds, __global float *bench_fma_out)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const float16 a = (float16)(0.999f), b = (float16)(1e-3f);
    float16 c0 = (float16)(i), c1 = c0 + 1.0f, c2 = c0 + 2.0f, c3 = c0 + 3.0f;
    float16 c4 = c0 + 4.0f, c5 = c0 + 5.0f, c6 = c0 + 6.0f, c7 = c0 + 7.0f;
    for (int r = 0; r < bench_fma_rounds; ++r) {
        c0 = c0 * a + b; c1 = c1 * a + b; c2 = c2 * a + b; c3 = c3 * a + b;
        c4 = c4 * a + b; c5 = c5 * a + b; c6 = c6 * a + b; c7 = c7 * a + b;
    }
    const float16 sum = ((c0 + c1) + (c2 + c3)) + ((c4 + c5) + (c6 + c7));
    store8(sum.lo, 2 * i, bench_fma_out);
    store8(sum.hi, 2 * i + 1, bench_fma_out);
}
