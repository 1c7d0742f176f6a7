"""1/f^β noise (paper section 3.1, after Ota et al. 2004): the design of the kernels' shaping
filter, its stationary start, the launches of kernels/noise.cl, and :func:`noise_series` for
users and plots.

The kernel filters white noise through first-order sections. Over the band [f_min, f_max] the
power spectrum falls as f^-β:

* pole-zero pairs, ``per_decade`` per decade, each pole at f_p and its zero at f_p·r^(b/2)
  (r = spacing ratio): each pair lowers the amplitude by r^(b/2) per period r, i.e. a power
  slope of -b on average;
* for β ≥ 2, one leaky integrator (pole at f_min, no zero) supplies -2 and the pairs the rest
  b = β - 2; for β < 2 the pairs supply all of it (b = β).

Outside the band the spectrum flattens below f_min (so signals stay bounded: no random walk) and
falls at the integrator's -2 (or flattens) above f_max. Output has unit standard deviation.
The filter starts in its stationary distribution (drawn by noise_init from the seed), so the
signal has no start-up transient.

Two banks run these kernels: the voxel particles' (``noise``) and, with gusts on, the gust
nodes' (``gust``), each with its own keys, state and stream of random numbers.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..constants import NOISE_LANES, STATE_RANK
from ..fields import Arrays, Field, Scalar

LAUNCH_ARGS = {
    "noise_init": {"stream_base": Scalar(np.uint32, "", "0 for the particles' bank, 2 for the gust nodes'")},
    "noise_advance": {"stream_base": Scalar(np.uint32, "", "0 for the particles' bank, 2 for the gust nodes'"),
                      "step": Scalar(np.uint32, "steps", "the simulation step being taken")},
}

# Each bank binds its own fields to the kernels' noise_* parameters.
BANKS = {
    "noise": {"count": "particles", "stream_base": 0, "noise_key": "particle_key", "noise_tree": "particle_tree"},
    "gust": {"count": "gust_nodes", "stream_base": 2, "noise_key": "gust_node_key", "noise_tree": "gust_node_tree",
             "noise_state": "gust_state", "noise_value": "gust_value", "noise_prev": "gust_prev"},
}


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
    variance = stationary_covariance(unit)[-1, -1] if unit.sections else 1.0
    return NoiseFilter(unit.zero, unit.pole, float(1.0 / math.sqrt(variance)))


def stationary_covariance(f: NoiseFilter) -> np.ndarray:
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


def state_factor(f: NoiseFilter) -> np.ndarray:
    """(K+1, R) float32 L with L Lᵀ ~ the stationary state covariance: its top R = min(4, K+1)
    eigenvectors scaled by sqrt(eigenvalue) (the filter's states are so correlated that four
    carry > 99.999% of the variance, for every β here; a full draw costs 8x more at start-up)."""
    if f.sections == 0:
        return np.zeros((1, 1), np.float32)
    w, V = np.linalg.eigh(stationary_covariance(f))
    order = np.argsort(w)[::-1][:STATE_RANK]
    return (V[:, order] * np.sqrt(np.clip(w[order], 0, None))).astype(np.float32)


def init(model, params, state, bank: str = "noise") -> None:
    """Draw a bank's filter state from its stationary distribution."""
    b = dict(BANKS[bank])
    count = model.dims[b.pop("count")]
    model.backend.launch("noise", "noise_init", count, params, model, state, **b)


def advance(model, params, state, step: int, bank: str = "noise") -> None:
    """One noise interval of a bank (``step``: its number): its value field (noise_value or
    gust_value) moves to its prev field and takes the new sample. Intervals before the first
    (the settle's, negative) draw their own numbers: the counter wraps round."""
    b = dict(BANKS[bank])
    count = model.dims[b.pop("count")]
    model.backend.launch("noise", "noise_advance", count, params, model, state, step=step & 0xFFFFFFFF,
                         items=-(-count // NOISE_LANES), **b)


def current(model, params, state, bank: str = "noise") -> None:
    """A bank's value field set to its filter's last output, without a step."""
    b = dict(BANKS[bank])
    count = model.dims[b.pop("count")]
    aliases = {k: v for k, v in b.items() if k in ("noise_state", "noise_value", "noise_prev")}
    model.backend.launch("noise", "noise_current", count, params, model, state, **aliases)


class _Series(Arrays):
    """The fields noise_series needs: n independent elements of one bank."""
    particle_key = Field(("n",), np.uint32, "", "keys", "noise")
    particle_tree = Field(("n",), np.int32, "", "trees (all 0)", "noise")
    tree_key = Field(("trees",), np.uint32, "", "each tree's key: its index", "noise")
    noise_zero = Field(("noise_sections",), np.float32, "", "filter zeros", "noise")
    noise_pole = Field(("noise_sections",), np.float32, "", "filter poles", "noise")
    noise_state_factor = Field(("noise_taps", "noise_rank"), np.float32, "", "stationary factor", "noise")
    noise_state = Field(("n", 3, "noise_taps"), np.float32, "", "filter state", "noise")
    noise_value = Field(("n", 3), np.float32, "", "output", "noise")
    noise_prev = Field(("n", 3), np.float32, "", "the output before", "noise")


def bank_arrays(backend, keys, trees, beta: float, dt: float, seed: int, f_min: float = 0.02, f_max: float = 20.0):
    """(arrays, params) of a standalone bank of len(keys) elements, its state drawn stationary:
    what :func:`noise_series` and the tests step with :func:`advance`."""
    from ..model import Params
    f = design(float(beta), float(dt), float(f_min), float(f_max))
    factor = state_factor(f)
    n = len(keys)
    trees = np.asarray(trees, np.int32)
    tree_count = int(trees.max(initial=0)) + 1
    dims = {"n": n, "particles": n, "trees": tree_count, "noise_sections": f.sections, "noise_taps": f.sections + 1,
            "noise_rank": factor.shape[1]}
    arrays = _Series.allocate(backend, dims, {
        "particle_key": np.asarray(keys, np.uint32), "particle_tree": trees,
        "tree_key": np.arange(tree_count, dtype=np.uint32),
        "noise_zero": f.zero, "noise_pole": f.pole, "noise_state_factor": factor})
    params = Params(dt=dt, seed=int(seed) & 0xFFFFFFFF, noise_sections=f.sections, noise_rank=factor.shape[1],
                    noise_gain=f.gain)
    init(arrays, params, arrays)
    return arrays, params


def noise_series(beta: float, steps: int, count: int, seed: int = 0, device=None, dt: float | None = None,
                 f_min: float | None = None, f_max: float | None = None) -> np.ndarray:
    """(count, steps) float32: ``count`` independent 1/f^β signals of unit variance, sampled
    every ``dt`` seconds, from the same kernel the simulation uses (signal j is particle j//3,
    axis j%3). ``dt``, ``f_min``, ``f_max``: the default scene's noise unless given (sampled at
    ``noise.rate``, 24 Hz at 24 fps and 3 substeps; its band). ``device``: as for
    :class:`clsway.Simulation` (``"numpy"`` for the reference)."""
    from ..runtime import get_backend
    from ..scene import Scene
    default = Scene()
    dt = 1.0 / default.noise_rate if dt is None else dt
    f_min = default.noise.f_min if f_min is None else f_min
    f_max = default.noise_f_max if f_max is None else f_max
    backend = get_backend(device)
    particles = (int(count) + 2) // 3
    arrays, params = bank_arrays(backend, np.arange(particles), np.zeros(particles), beta, dt, seed, f_min, f_max)
    out = np.empty((int(steps), particles, 3), np.float32)
    for step in range(int(steps)):
        advance(arrays, params, arrays, step)
        backend.download_into(arrays.noise_value, out[step])
    backend.finish()
    return np.ascontiguousarray(out.reshape(int(steps), -1)[:, :count].T)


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
