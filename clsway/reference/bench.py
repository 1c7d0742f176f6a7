"""Reference for kernels/bench.cl."""
import numpy as np


def bench_copy(count, bench_src, bench_dst):
    np.asarray(bench_dst).reshape(-1, 4)[:count] = np.asarray(bench_src).reshape(-1, 4)[:count]


def bench_fma(count, bench_fma_rounds, bench_fma_out):
    """float64 FMA chains (the kernel's are fused float32: they agree to float32 round-off)."""
    c = np.arange(count, dtype=np.float64)[:, None, None] + np.arange(8)[None, :, None] + np.zeros(16)
    for _ in range(int(bench_fma_rounds)):
        c = c * float(np.float32(0.999)) + float(np.float32(1e-3))
    s = c.sum(axis=1)
    np.asarray(bench_fma_out).reshape(-1, 16)[:count] = s
