"""Reference for kernels/bench.cl."""
import numpy as np


def bench_copy(src):
    return np.array(src, np.float32, copy=True)
