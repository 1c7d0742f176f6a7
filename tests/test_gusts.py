"""The wind's push as a viewer needs it (docs/method.md, "Gusts"): it grows as the square of the
wind's speed (improved; the paper's push does not grow with it at all), gusts come with the
spectrum asked for, and they travel down the path as fronts at the wind's speed."""
import numpy as np
import pytest

from clsway.scene import WindSpec, WindStageSpec
from clsway.stages.wind import GUST_BAND, gust_factor
from test_wind import DT, Rig

BOX = (np.array([[-5.0, 0, -5]]), np.array([[70.0, 12, 5]]), np.array([0.12], np.float32))


def cluster(x: float) -> np.ndarray:
    """Voxel particles every 0.25 m over 1.5 m x 1.5 m across a straight path at y = 5, z = 0."""
    y, z = np.meshgrid(np.arange(-0.75, 0.76, 0.25), np.arange(-0.75, 0.76, 0.25), indexing="ij")
    return np.column_stack([np.full(y.size, x), 5.0 + y.ravel(), z.ravel()]).astype(np.float32)


def rig(rt, speed, paper=False, gust=0.0, period=4.0, at=(30.0,)):
    spec = WindSpec(points=[(0, 5, 0), (60, 5, 0)], speed=speed, speed_jitter=0.0, gust=gust, gust_period=period,
                    stages=[WindStageSpec(births=200, cone=1.0, lifetime=60.0 / speed + 1.0)])
    g = np.concatenate([cluster(x) for x in at])
    P = len(g)
    return Rig(rt, [spec], BOX, paper=paper, particles=(g, np.zeros((P, 3), np.float32), np.zeros(P, np.int32)))


def pushes(field, steps: int, groups: int = 1) -> np.ndarray:
    """(steps, groups) total |F_big| over each group of particles (equal, consecutive), per step."""
    field.warm_up()
    out = []
    for step in range(steps):
        field.step(step)
        field.collide()
        f = np.linalg.norm(field.state.host("particle_force_big"), axis=1)
        out.append(f.reshape(groups, -1).sum(1))
    return np.array(out)


@pytest.mark.parametrize("paper", [False, True], ids=["improved", "paper"])
def test_the_push_grows_as_the_square_of_the_wind_speed(rt, paper):
    """Twice the speed spreads a frame's births over twice the path: half the wind particles meet
    a voxel particle, each bringing twice the velocity. Improved: a hit weighs |v|^2 / v0^2, so the
    push grows 4x, as drag does; the paper's eq. 5 gives the same push at any speed."""
    slow, fast = (pushes(rig(rt, v, paper), 96).mean() for v in (4.0, 8.0))
    ratio = fast / slow
    if paper:
        assert 0.8 < ratio < 1.25, ratio
    else:
        assert 3.4 < ratio < 4.6, ratio


def test_gust_spectrum_peaks_at_its_period_and_is_unit_rms():
    period = 10.0
    t = np.arange(0, 4000, 0.25)
    g = gust_factor(t, 0.15, period, seed=3, wind=0)
    signal = (g - 1) / 0.15
    assert abs(signal.std() - 1) < 0.05
    power = np.abs(np.fft.rfft(signal * np.hanning(len(t)))) ** 2
    f = np.fft.rfftfreq(len(t), 0.25)
    band = (f >= GUST_BAND[0] / period) & (f <= GUST_BAND[1] / period)
    octave = np.geomspace(GUST_BAND[0] / period, GUST_BAND[1] / period, 13)
    per_octave = [power[(f >= a) & (f < b)].sum() for a, b in zip(octave[:-1], octave[1:])]
    peak = np.sqrt(octave[np.argmax(per_octave)] * octave[np.argmax(per_octave) + 1])
    assert 0.5 / period < peak < 2.0 / period  # the strongest gusts come about every period
    # and the spectrum goes on through a crown's sway (0.2-0.6 Hz): not a single tone
    sway = (f >= 0.2) & (f <= 0.6)
    assert power[sway].sum() > 0.05 * power[band].sum()


def test_gusts_travel_down_the_path_at_the_wind_speed(rt):
    """Each particle keeps its birth speed: a gust born at the start reaches a cluster 30 m further
    down 30 m / 6 m/s = 5 s after it crossed one at 10 m."""
    steps = 96 * 30
    push = pushes(rig(rt, 6.0, gust=0.3, period=3.0, at=(10.0, 40.0)), steps, groups=2)
    up, down = (push[:, k] - push[:, k].mean() for k in range(2))
    lags = np.arange(0, 96 * 10)
    corr = [np.dot(up[: steps - k], down[k:]) / (steps - k) for k in lags]
    lag = lags[int(np.argmax(corr))] * DT
    assert abs(lag - 5.0) < 0.6, lag
    assert max(corr) > 0.5 * up.std() * down.std()
