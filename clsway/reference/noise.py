"""Reference for kernels/noise.cl."""
from __future__ import annotations

import numpy as np

from .philox import normal_pair, philox4x32

NOISE_KEY1 = 0x6E6F6973


def white(count: int, seed: int, step: int) -> np.ndarray:
    """(count,3) float32: the kernel's white normals for one step."""
    i = np.arange(count, dtype=np.uint32)
    def words(stream):
        ctr = np.stack([i, np.full(count, step, np.uint32), np.full(count, stream, np.uint32), np.zeros(count, np.uint32)], 1)
        return philox4x32(ctr, (seed, NOISE_KEY1))
    r0, r1 = words(0), words(1)
    n0, n1 = normal_pair(r0[:, 0], r0[:, 1])
    n2, _ = normal_pair(r1[:, 0], r1[:, 1])
    return np.stack([n0, n1, n2], 1)


def noise_advance(seed, step, gain, section_zero, section_pole, noise_state):
    """One step. noise_state (P,3,K+1) float32 is updated in place, as in the kernel; returns
    noise_value (P,3) float32."""
    z = np.asarray(section_zero, np.float32)
    p = np.asarray(section_pole, np.float32)
    s = noise_state
    x = np.float32(gain) * white(s.shape[0], seed, step)
    for k in range(len(z)):
        y = (x - z[k] * s[:, :, k]) + p[k] * s[:, :, k + 1]
        s[:, :, k] = x
        x = y.astype(np.float32)
    s[:, :, len(z)] = x
    return x
