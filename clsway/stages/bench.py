"""The streaming copy and the FMA chains that measure a device's memory bandwidth and arithmetic
peak (kernels/bench.cl)."""
from __future__ import annotations

import math
import time

import numpy as np

from ..fields import Field, Scalar

LAUNCH_ARGS = {"bench_copy": {
    "bench_src": Field(("n", 4), np.float32, "", "in", "bench"),
    "bench_dst": Field(("n", 4), np.float32, "", "out: a copy of bench_src", "bench"),
}, "bench_fma": {
    "bench_fma_rounds": Scalar(np.int32, "", "iterations of the FMA loop"),
    "bench_fma_out": Field(("m", 16), np.float32, "", "out: the FMA chains' sums", "bench"),
}}
FMA_CHAINS, FMA_LANES = 8, 16  # per iteration of bench_fma's loop


def copy(backend, count: int, src, dst) -> None:
    backend.launch("bench", "bench_copy", count, bench_src=src, bench_dst=dst, local_size=256)


def _best_seconds(backend, launch, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls of ``launch`` (after one untimed, which builds the program)."""
    launch()
    backend.finish()
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        launch()
        backend.finish()
        best = min(best, time.perf_counter() - t)
    return best


def bandwidth(backend, megabytes: int = 256, repeats: int = 5) -> float:
    """Memory bandwidth (GB/s: bytes read + written per second) of a streaming copy, best of ``repeats``."""
    n = megabytes * 2**20 // 16
    src, dst = backend.zeros((n, 4), np.float32), backend.zeros((n, 4), np.float32)
    return 2 * n * 16 / _best_seconds(backend, lambda: copy(backend, n, src, dst), repeats) / 1e9


def fma(backend, count: int, rounds: int, out) -> None:
    backend.launch("bench", "bench_fma", count, bench_fma_rounds=rounds, bench_fma_out=out, local_size=64)


def fma_peak(backend, items: int = 1 << 14, rounds: int = 2048, repeats: int = 5) -> float:
    """Arithmetic peak (GFLOP/s, a multiply-add counted as 2 flops) of independent float32
    multiply-add chains, unfused as every kernel's arithmetic is, best of ``repeats``."""
    out = backend.zeros((items, FMA_LANES), np.float32)
    seconds = _best_seconds(backend, lambda: fma(backend, items, rounds, out), repeats)
    return 2.0 * items * rounds * FMA_CHAINS * FMA_LANES / seconds / 1e9
