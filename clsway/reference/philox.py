"""Philox4x32-10 (Salmon et al. 2011, Random123) in NumPy, bit-identical to
pyopencl-random123/philox.cl: the kernels' and the references' random numbers are the same."""
from __future__ import annotations

import numpy as np

M0, M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
W0, W1 = np.uint32(0x9E3779B9), np.uint32(0xBB67AE85)
MASK = np.uint64(0xFFFFFFFF)


def philox4x32(counter, key, rounds: int = 10) -> np.ndarray:
    """counter (N,4) uint32, key (2,) uint32 -> (N,4) uint32."""
    c = np.array(counter, dtype=np.uint32).reshape(-1, 4).T.copy()
    k0, k1 = np.uint32(key[0]), np.uint32(key[1])
    with np.errstate(over="ignore"):
        for r in range(rounds):
            if r:
                k0, k1 = np.uint32(k0 + W0), np.uint32(k1 + W1)
            p0 = M0 * c[0].astype(np.uint64)
            p1 = M1 * c[2].astype(np.uint64)
            hi0, lo0 = (p0 >> np.uint64(32)).astype(np.uint32), (p0 & MASK).astype(np.uint32)
            hi1, lo1 = (p1 >> np.uint64(32)).astype(np.uint32), (p1 & MASK).astype(np.uint32)
            c = np.stack([hi1 ^ c[1] ^ k0, lo1, hi0 ^ c[3] ^ k1, lo0])
    return c.T


def normal_pair(a, b):
    """The kernels' Box-Muller on two uint32 words -> two float32 normals."""
    u1 = ((np.asarray(a) >> 8).astype(np.float32) + np.float32(1)) * np.float32(2.0 ** -24)
    u2 = (np.asarray(b) >> 8).astype(np.float32) * np.float32(2.0 ** -24)
    r = np.sqrt(np.float32(-2) * np.log(u1))
    t = np.float32(6.283185307179586) * u2
    return (r * np.cos(t)).astype(np.float32), (r * np.sin(t)).astype(np.float32)
