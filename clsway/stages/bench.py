"""The streaming copy that measures a device's memory bandwidth (kernels/bench.cl)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..fields import Field

LAUNCH_ARGS = {"bench_copy": {
    "bench_src": Field(("n", 4), np.float32, "", "in", "bench"),
    "bench_dst": Field(("n", 4), np.float32, "", "out: a copy of bench_src", "bench"),
}}


def copy(backend, count: int, src, dst) -> None:
    backend.launch("bench", "bench_copy", count, bench_src=src, bench_dst=dst, local_size=256)


def bandwidth(backend, megabytes: int = 256, repeats: int = 5) -> float:
    """Memory bandwidth (GB/s: bytes read + written per second) of a streaming copy, best of ``repeats``."""
    n = megabytes * 2**20 // 16
    src, dst = backend.zeros((n, 4), np.float32), backend.zeros((n, 4), np.float32)
    copy(backend, n, src, dst)
    backend.finish()
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        copy(backend, n, src, dst)
        backend.finish()
        best = min(best, time.perf_counter() - t)
    return 2 * n * 16 / best / 1e9
