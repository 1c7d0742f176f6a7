"""1/f^β noise (paper §3.1, after Ota et al. 2004): design of the kernel's shaping filter, its
stationary start, and :func:`noise_series` for users and plots.

The kernel (kernels/noise.cl) filters white normals through first-order sections. Over the band
[f_min, f_max] the power spectrum falls as f^-β:

* pole-zero pairs, ``per_decade`` per decade, each pole at f_p and its zero at f_p·r^(b/2)
  (r = spacing ratio): each pair lowers the amplitude by r^(b/2) per period r, i.e. a power
  slope of -b on average;
* for β ≥ 2, one leaky integrator (pole at f_min, no zero) supplies -2 and the pairs the rest
  b = β - 2; for β < 2 the pairs supply all of it (b = β).

Outside the band the spectrum flattens below f_min (so signals stay bounded: no random walk) and
falls at the integrator's -2 (or flattens) above f_max. Output has unit standard deviation.
The filter starts in its stationary distribution (drawn by the noise_init kernel from the
seed), so the signal has no start-up transient.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import ops
from .runtime import get_runtime


@dataclass(frozen=True)
class NoiseFilter:
    zero: np.ndarray   # (K,) float32
    pole: np.ndarray   # (K,) float32
    gain: float        # input gain for unit output variance

    @property
    def sections(self) -> int:
        return len(self.pole)

    def matrices(self):
        """State-space form s' = A s + B ξ of the kernel's update (state K+1, as in noise.cl)."""
        K = self.sections
        z, p = self.zero.astype(np.float64), self.pole.astype(np.float64)

        def update(s, xi):
            s = s.copy()
            x = self.gain * xi
            for k in range(K):
                y = x - z[k] * s[k] + p[k] * s[k + 1]
                s[k] = x
                x = y
            s[K] = x
            return s

        A = np.stack([update(e, 0.0) for e in np.eye(K + 1)], 1)
        B = update(np.zeros(K + 1), 1.0)
        return A, B


@functools.lru_cache(maxsize=64)
def design(beta: float, dt: float, f_min: float = 0.02, f_max: float = 20.0, per_decade: int = 3) -> NoiseFilter:
    if not 0.0 <= beta <= 4.0:
        raise ValueError(f"beta must be in [0, 4], got {beta}")
    if not 0 < f_min < f_max:
        raise ValueError(f"need 0 < f_min < f_max, got {f_min}, {f_max}")
    zeros, poles = [], []
    b = beta
    if beta >= 2.0:
        zeros.append(0.0)
        poles.append(math.exp(-2 * math.pi * f_min * dt))
        b = beta - 2.0
    if b > 0:
        n = max(int(math.ceil(math.log10(f_max / f_min) * per_decade)), 1)
        r = (f_max / f_min) ** (1.0 / n)
        for k in range(n):
            fp = f_min * r ** k
            zeros.append(math.exp(-2 * math.pi * fp * r ** (b / 2) * dt))
            poles.append(math.exp(-2 * math.pi * fp * dt))
    unit = NoiseFilter(np.array(zeros, np.float32), np.array(poles, np.float32), 1.0)
    variance = _stationary_covariance(unit)[-1, -1] if unit.sections else 1.0
    return NoiseFilter(unit.zero, unit.pole, float(1.0 / math.sqrt(variance)))


def _stationary_covariance(f: NoiseFilter) -> np.ndarray:
    """P = Σ_j A^j B Bᵀ (Aᵀ)^j by doubling (converges as the slowest pole^(2^m) -> 0)."""
    A, B = f.matrices()
    P = np.outer(B, B)
    Ak = A.copy()
    for _ in range(64):
        P = P + Ak @ P @ Ak.T
        Ak = Ak @ Ak
        if np.abs(Ak).max() < 1e-30:
            break
    return 0.5 * (P + P.T)


STATE_RANK = 4  # eigenvectors of the stationary covariance drawn at the start: > 99.999% of its variance


def state_factor(f: NoiseFilter) -> np.ndarray:
    """(K+1, R) float32 L with L Lᵀ ~ the stationary state covariance: its top R = min(4, K+1)
    eigenvectors scaled by sqrt(eigenvalue) (the filter's states are so correlated that four
    carry > 99.999% of the variance, for every β here; a full draw costs 8x more at start-up)."""
    if f.sections == 0:
        return np.zeros((1, 1), np.float32)
    w, V = np.linalg.eigh(_stationary_covariance(f))
    order = np.argsort(w)[::-1][:STATE_RANK]
    return (V[:, order] * np.sqrt(np.clip(w[order], 0, None))).astype(np.float32)


class NoiseBank:
    """The device state of ``count`` particles' noise, keyed by (tree, dense corner index);
    ``advance(step)`` fills ``d_value``."""

    def __init__(self, rt, particle_key: np.ndarray, particle_tree: np.ndarray, beta: float, dt: float, seed: int,
                 f_min: float = 0.02, f_max: float = 20.0, stream_base: int = 0):
        self.rt, self.count, self.seed = rt, len(particle_key), int(seed) & 0xFFFFFFFF
        self.stream_base = int(stream_base)
        self.filter = design(float(beta), float(dt), float(f_min), float(f_max))
        self.d_key = rt.to_device(np.asarray(particle_key, np.uint32))
        self.d_tree = rt.to_device(np.asarray(particle_tree, np.int32))
        self.d_zero = rt.to_device(self.filter.zero)
        self.d_pole = rt.to_device(self.filter.pole)
        self.d_state = rt.empty(self.count * 3 * (self.filter.sections + 1) * 4)
        factor = state_factor(self.filter)
        ops.noise_init(rt, self.count, self.seed, self.stream_base, self.filter.sections, factor.shape[1], self.d_key,
                       self.d_tree, rt.to_device(factor), self.d_state)
        self.d_value = rt.empty(self.count * 12)

    def advance(self, step: int) -> None:
        ops.noise_advance(self.rt, self.count, self.seed, self.stream_base, step, self.filter.sections, self.filter.gain,
                          self.d_key, self.d_tree, self.d_zero, self.d_pole, self.d_state, self.d_value)


def noise_series(beta: float, steps: int, count: int, seed: int = 0, device=None, dt: float = 1 / 96,
                 f_min: float = 0.02, f_max: float = 20.0) -> np.ndarray:
    """(count, steps) float32: ``count`` independent 1/f^β signals of unit variance, sampled
    every ``dt`` seconds, from the same kernel the simulation uses (signal j is particle j//3,
    axis j%3)."""
    rt = get_runtime(device)
    particles = (int(count) + 2) // 3
    bank = NoiseBank(rt, np.arange(particles), np.zeros(particles), beta, dt, seed, f_min, f_max)
    out = np.empty((int(steps), particles * 3), np.float32)
    for step in range(int(steps)):
        bank.advance(step)
        rt.to_host_into(bank.d_value, out[step], wait=False)
    rt.queue.finish()
    return np.ascontiguousarray(out[:, :count].T)


def spectrum_slope(signals: np.ndarray, dt: float, f_lo: float, f_hi: float, bins_per_decade: int = 10):
    """Fitted log-log slope of the Hann-windowed periodogram averaged over signals, in
    [f_lo, f_hi]; returns (slope, log-binned frequencies, log-binned power)."""
    x = signals - signals.mean(axis=1, keepdims=True)
    n = x.shape[1]
    window = np.hanning(n)
    power = (np.abs(np.fft.rfft(x * window, axis=1)) ** 2).mean(0)
    freq = np.fft.rfftfreq(n, dt)
    edges = np.logspace(np.log10(f_lo), np.log10(f_hi), int(round(np.log10(f_hi / f_lo) * bins_per_decade)) + 1)
    fc, pc = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (freq >= a) & (freq < b)
        if sel.any():
            fc.append(np.exp(np.log(freq[sel]).mean()))
            pc.append(power[sel].mean())
    fc, pc = np.array(fc), np.array(pc)
    slope = np.polyfit(np.log10(fc), np.log10(pc), 1)[0]
    return float(slope), fc, pc
