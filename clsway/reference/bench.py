"""Reference for kernels/bench.cl."""
import numpy as np


def bench_copy(count, bench_src, bench_dst):
    np.asarray(bench_dst).reshape(-1, 4)[:count] = np.asarray(bench_src).reshape(-1, 4)[:count]
