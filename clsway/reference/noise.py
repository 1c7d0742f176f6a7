"""Reference for kernels/noise.cl."""
from __future__ import annotations

import numpy as np

from ..constants import NOISE_INIT_KEY, NOISE_KEY
from .philox import normal_pair, philox4x32


def _words(key0, tree, word1, word2, seed, key1):
    n = len(key0)
    ctr = np.stack([np.asarray(key0, np.uint32), np.full(n, word1, np.uint32), np.full(n, word2, np.uint32),
                    np.asarray(tree, np.uint32)], 1)
    return philox4x32(ctr, (seed, key1))


def uniform_unit_variance(word) -> np.ndarray:
    """The kernel's uniform number of unit variance from a 32-bit word (exact in float32)."""
    u = ((np.asarray(word) >> 9).astype(np.float32) + np.float32(0.5)) * np.float32(2.0 ** -23) - np.float32(0.5)
    return (u * np.float32(3.4641016151377544)).astype(np.float32)


def white(noise_key, noise_tree, seed: int, step: int, stream_base: int = 0) -> np.ndarray:
    """(n,3) float32: the kernel's white input for one step (uniform, unit variance)."""
    r = _words(noise_key, noise_tree, step, stream_base, seed, NOISE_KEY)
    return np.stack([uniform_unit_variance(r[:, k]) for k in range(3)], 1)


def _tree_keys(noise_tree, tree_key, count) -> np.ndarray:
    return np.asarray(tree_key, np.uint32)[np.asarray(noise_tree)[:count]]


def noise_init(count, seed, stream_base, noise_sections, noise_rank, noise_key, noise_tree, tree_key,
               noise_state_factor, noise_state):
    n = int(noise_sections) + 1
    rank = int(noise_rank)
    L = np.asarray(noise_state_factor, np.float32).reshape(n, rank)
    key, tree = np.asarray(noise_key)[:count], _tree_keys(noise_tree, tree_key, count)
    state = noise_state.reshape(-1, 3, n)
    for axis in range(3):
        z = []
        for q in range((rank + 1) // 2):
            w = _words(key, tree, 0xFFFFFFFF, 512 * int(stream_base) + 2 + 8 * axis + q, seed, NOISE_INIT_KEY)
            z += list(normal_pair(w[:, 0], w[:, 1]))
        state[:count, axis] = np.stack(z[:rank], 1) @ L.T


def noise_advance(count, seed, stream_base, step, noise_sections, noise_gain, noise_key, noise_tree, tree_key,
                  noise_zero, noise_pole, noise_state, noise_value, noise_prev):
    noise_prev.reshape(-1, 3)[:count] = noise_value.reshape(-1, 3)[:count]
    K = int(noise_sections)
    z = np.asarray(noise_zero, np.float32)
    p = np.asarray(noise_pole, np.float32)
    s = noise_state.reshape(-1, 3, K + 1)[:count]
    x = np.float32(noise_gain) * white(np.asarray(noise_key)[:count], _tree_keys(noise_tree, tree_key, count), seed,
                                       step, stream_base)
    for k in range(K):
        y = (x - z[k] * s[:, :, k]) + p[k] * s[:, :, k + 1]
        s[:, :, k] = x
        x = y.astype(np.float32)
    s[:, :, K] = x
    noise_value.reshape(-1, 3)[:count] = x


def noise_current(count, noise_sections, noise_state, noise_value, noise_prev):
    K = int(noise_sections)
    noise_value.reshape(-1, 3)[:count] = noise_state.reshape(-1, 3, K + 1)[:count, :, K]
    noise_prev.reshape(-1, 3)[:count] = noise_value.reshape(-1, 3)[:count]
