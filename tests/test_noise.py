import numpy as np
import pytest

import clsway

from clsway.backend import NumpyBackend
from clsway.reference import noise as ref_noise
from clsway.stages import noise
from clsway.reference.philox import philox4x32

DT = 1 / 96


def test_philox_port_matches_random123_known_answer():
    # Random123's published known-answer test for philox4x32-10.
    out = philox4x32([[0, 0, 0, 0]], (0, 0))
    assert out[0].tolist() == [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]
    out = philox4x32([[0xFFFFFFFF] * 4], (0xFFFFFFFF, 0xFFFFFFFF))
    assert out[0].tolist() == [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]


def keys(P, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 2 ** 32, P, dtype=np.uint64).astype(np.uint32), rng.integers(0, 200, P).astype(np.int32)


def test_bank_matches_reference_bit_for_bit(rt):
    """Seeded random keys, a stationary start, 20 steps on the device and in NumPy: the white
    input is integer Philox words and power-of-two scaling, the sections run with FMA off, so
    the signals agree to the last bit (the start's Box-Muller normals differ by libm ulps: the
    NumPy bank starts from the device's state)."""
    key, tree = keys(37)
    arrays, params = noise.bank_arrays(rt, key, tree, 2.5, DT, seed=11)
    reference = arrays.clone(NumpyBackend())
    for step in range(20):
        noise.advance(arrays, params, arrays, step)
        noise.advance(reference, params, reference, step)
    np.testing.assert_array_equal(arrays.host("noise_value"), reference.host("noise_value"))
    np.testing.assert_array_equal(arrays.host("noise_state"), reference.host("noise_state"))


def test_init_matches_reference_and_is_stationary(rt):
    f = noise.design(2.5, DT)
    key, tree = keys(4000, seed=1)
    arrays, params = noise.bank_arrays(rt, key, tree, 2.5, DT, seed=3)
    reference, _ = noise.bank_arrays(NumpyBackend(), key, tree, 2.5, DT, seed=3)
    got = arrays.host("noise_state")
    # Box-Muller's log/cos: last bits differ between libm and the device
    np.testing.assert_allclose(got, reference.host("noise_state"), rtol=0, atol=1e-5)
    # The rank-4 factor keeps the whole covariance: L L^T matches it to 1e-4 of its largest entry.
    factor = noise.state_factor(f)
    P_full = noise.stationary_covariance(f)
    assert np.abs(factor.astype(np.float64) @ factor.T - P_full).max() < 1e-4 * np.abs(P_full).max()
    # The output slot's variance is 1 from the start: no transient.
    assert got[:, :, -1].std() == pytest.approx(1.0, abs=0.05)


def test_white_input_follows_the_reference_words(rt):
    """The kernel's random words equal the NumPy Philox port, and the white input made of them is
    the same to the last bit: the same seed gives the same signal on any device."""
    f = noise.design(0.0, DT)  # no sections: output = white noise
    key, tree = keys(64, seed=2)
    arrays, params = noise.bank_arrays(rt, key, tree, 0.0, DT, seed=5)
    noise.advance(arrays, params, arrays, 9)
    got = arrays.host("noise_value")
    want = ref_noise.white(key, tree, 5, 9) * np.float32(f.gain)
    np.testing.assert_array_equal(got, want)
    assert abs(want.std() - 1) < 0.15 and np.abs(want).max() <= 3.4641017  # unit variance, uniform
    # Another stream (the gust nodes') draws other numbers from the same keys, to the bit.
    arrays.write("noise_state", np.zeros_like(arrays.host("noise_state")))
    rt.launch("noise", "noise_advance", 64, params, arrays, arrays, step=9, stream_base=2, noise_key="particle_key",
              noise_tree="particle_tree")
    other = arrays.host("noise_value")
    np.testing.assert_array_equal(other, ref_noise.white(key, tree, 5, 9, 2) * np.float32(f.gain))
    assert abs(np.corrcoef(other.ravel(), got.ravel())[0, 1]) < 0.2


def test_a_corner_has_the_same_signal_however_sparse_the_lattice(rt):
    from clsway.lattice import build_lattice
    from clsway.trees import generate
    t = generate("conifer", seed=2)
    sparse, dense = build_lattice(t, 0.5, shell=1, fill=0), build_lattice(t, 0.5, shell=3, fill=4)
    common, i_s, i_d = np.intersect1d(sparse.particle_key, dense.particle_key, return_indices=True)
    assert len(common) == sparse.particle_count < dense.particle_count
    np.testing.assert_allclose(sparse.particle_rest[i_s], dense.particle_rest[i_d], atol=1e-5)
    a, pa = noise.bank_arrays(rt, sparse.particle_key, np.zeros(sparse.particle_count), 2.5, DT, seed=4)
    b, pb = noise.bank_arrays(rt, dense.particle_key, np.zeros(dense.particle_count), 2.5, DT, seed=4)
    for step in range(5):
        noise.advance(a, pa, a, step)
        noise.advance(b, pb, b, step)
    np.testing.assert_array_equal(a.host("noise_value")[i_s], b.host("noise_value")[i_d])


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 2.5, 3.0])
def test_spectrum_falls_as_f_to_the_minus_beta_over_two_decades(beta):
    signals = noise.noise_series(beta, 2 ** 14, 24, seed=1, dt=DT)
    slope, freq, _ = noise.spectrum_slope(signals, DT, 0.05, 5.0)
    assert freq[-1] / freq[0] > 80  # two decades, log-binned
    assert slope == pytest.approx(-beta, abs=0.1)
    assert signals.std() == pytest.approx(1.0, abs=0.15)  # unit variance, stationary from step 0
    assert np.all(np.isfinite(signals))


@pytest.mark.parametrize("beta", [1.0, 2.5])
def test_signals_of_particles_and_axes_are_uncorrelated(beta):
    s = noise.noise_series(beta, 2 ** 13, 30, seed=2, dt=DT).astype(np.float64)
    # Increments: a finite record of red noise holds only a few cycles of its slowest band, so raw
    # sample correlations scatter widely even for independent signals; increments do not.
    c = np.corrcoef(np.diff(s, axis=1))
    off = c[~np.eye(len(c), dtype=bool)]
    assert np.abs(off).max() < 0.05
    # Raw signals: across the 435 pairs the correlations average out to zero.
    raw = np.corrcoef(s)[~np.eye(len(s), dtype=bool)]
    assert abs(raw.mean()) < 0.05


def test_same_seed_same_bits_whatever_the_work_group_size(rt, monkeypatch):
    a = noise.noise_series(2.5, 64, 30, seed=7, device=rt)
    b = noise.noise_series(2.5, 64, 30, seed=7, device=rt)
    np.testing.assert_array_equal(a, b)
    enqueue = type(rt).enqueue
    monkeypatch.setattr(type(rt), "enqueue", lambda self, k, n, *args, local_size=64, items=None: enqueue(self, k, n, *args, local_size=8, items=items))
    c = noise.noise_series(2.5, 64, 30, seed=7, device=rt)
    np.testing.assert_array_equal(a, c)
    assert not np.array_equal(a, noise.noise_series(2.5, 64, 30, seed=8, device=rt))


def test_design_rejects_bad_parameters():
    with pytest.raises(ValueError, match="beta"):
        noise.design(5.0, DT)
    with pytest.raises(ValueError, match="f_min"):
        noise.design(1.0, DT, f_min=2.0, f_max=1.0)


def _seen_by_the_lattice(scene, beta, intervals, count=24):
    """The noise as the lattice of ``scene`` sees it, every step: the samples at noise.rate, each
    step blending the last two (lattice.noise_blend), as Simulation.step draws and blends them."""
    from clsway.stages.lattice import noise_blend
    stride = scene.noise_stride
    samples = noise.noise_series(beta, intervals + 1, count, seed=1, dt=1 / scene.noise_rate, f_max=scene.noise_f_max)
    steps = np.arange(intervals * stride)
    interval = steps // stride
    w = np.array([noise_blend(int(n), stride) for n in steps], np.float32)
    return (1 - w) * samples[:, np.maximum(interval - 1, 0)] + w * samples[:, interval], samples


NOISE_SCENES = {"default": clsway.Scene(), "even-substeps": clsway.Scene(time=clsway.TimeSpec(substeps=4))}


@pytest.mark.parametrize("beta", [1.0, 2.5])
@pytest.mark.parametrize("name", NOISE_SCENES)
def test_the_interpolated_noise_the_lattice_sees_keeps_its_slope(beta, name):
    """The default scene samples the noise at 24 Hz (fps: 3 substeps, so 2 x fps does not divide the
    72 Hz step rate; f_max 4.8 Hz) and each step blends the last two samples; an even number of
    substeps samples at 2 x fps (48 Hz at 4 substeps, f_max 9.6 Hz). Over the two decades below
    f_max the spectrum the lattice sees still falls as f^-beta."""
    scene = NOISE_SCENES[name].validate()
    assert (scene.noise_rate, scene.noise_stride) == ((24.0, 3) if name == "default" else (48.0, 2))
    seen, _ = _seen_by_the_lattice(scene, beta, 2 ** 14)
    f_max = scene.noise_f_max
    slope, freq, _ = noise.spectrum_slope(seen, scene.dt, f_max / 100, f_max)
    assert freq[-1] / freq[0] > 75  # the two decades' log-bin centres
    assert slope == pytest.approx(-beta, abs=0.1)


def test_the_default_noise_moves_in_even_steps_between_its_samples():
    """Within a noise interval the default scene's lattice sees the noise move linearly: every step
    of an interval the same increment, a third of the samples' difference, so the forcing has no
    jump a step (the step rate's 72 Hz ring would ride on one), and it passes every sample."""
    scene = clsway.Scene().validate()
    stride = scene.noise_stride
    seen, samples = _seen_by_the_lattice(scene, 2.5, 64, count=6)
    steps = np.diff(seen, axis=1)[:, stride - 1:]  # from the first sample reached on: sample k to k + 1 in each group
    per_interval = steps[:, : (steps.shape[1] // stride) * stride].reshape(len(seen), -1, stride)
    np.testing.assert_allclose(per_interval, per_interval[:, :, :1].repeat(stride, 2), rtol=0, atol=2e-6)
    np.testing.assert_allclose(per_interval[:, :, 0] * stride, np.diff(samples, axis=1)[:, :per_interval.shape[1]],
                               rtol=0, atol=1e-5)
    np.testing.assert_array_equal(seen[:, stride - 1::stride][:, :20], samples[:, :20])
