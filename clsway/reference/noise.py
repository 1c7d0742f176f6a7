"""Reference for kernels/noise.cl."""
from __future__ import annotations

import numpy as np

from .philox import normal_pair, philox4x32

NOISE_KEY1 = 0x6E6F6973
INIT_KEY1 = 0x696E6974


def _words(key0, tree, word1, word2, seed, key1):
    n = len(key0)
    ctr = np.stack([np.asarray(key0, np.uint32), np.full(n, word1, np.uint32), np.full(n, word2, np.uint32),
                    np.asarray(tree, np.uint32)], 1)
    return philox4x32(ctr, (seed, key1))


def uniform_unit_variance(word) -> np.ndarray:
    """The kernel's uniform number of unit variance from a 32-bit word (exact in float32)."""
    u = ((np.asarray(word) >> 9).astype(np.float32) + np.float32(0.5)) * np.float32(2.0 ** -23) - np.float32(0.5)
    return (u * np.float32(3.4641016151377544)).astype(np.float32)


def white(particle_key, particle_tree, seed: int, step: int, stream_base: int = 0) -> np.ndarray:
    """(P,3) float32: the kernel's white input for one step (uniform, unit variance)."""
    r = _words(particle_key, particle_tree, step, stream_base, seed, NOISE_KEY1)
    return np.stack([uniform_unit_variance(r[:, k]) for k in range(3)], 1)


def noise_init(seed, stream_base, sections, rank, particle_key, particle_tree, state_factor):
    """(P,3,K+1) float32 stationary start, as the kernel draws it."""
    n = sections + 1
    P = len(particle_key)
    L = np.asarray(state_factor, np.float32).reshape(n, rank)
    out = np.zeros((P, 3, n), np.float32)
    for axis in range(3):
        z = []
        for q in range((rank + 1) // 2):
            w = _words(particle_key, particle_tree, 0xFFFFFFFF, 512 * stream_base + 2 + 8 * axis + q, seed, INIT_KEY1)
            z += list(normal_pair(w[:, 0], w[:, 1]))
        out[:, axis] = np.stack(z[:rank], 1) @ L.T
    return out


def noise_advance(seed, stream_base, step, gain, particle_key, particle_tree, section_zero, section_pole, noise_state):
    """One step. noise_state (P,3,K+1) float32 is updated in place, as in the kernel; returns
    noise_value (P,3) float32."""
    z = np.asarray(section_zero, np.float32)
    p = np.asarray(section_pole, np.float32)
    s = noise_state
    x = np.float32(gain) * white(particle_key, particle_tree, seed, step, stream_base)
    for k in range(len(z)):
        y = (x - z[k] * s[:, :, k]) + p[k] * s[:, :, k + 1]
        s[:, :, k] = x
        x = y.astype(np.float32)
    s[:, :, len(z)] = x
    return x
