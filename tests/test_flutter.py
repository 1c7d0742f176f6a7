"""Leaves in the wind (docs/method.md, "Flutter"): the flutter signal's band, the hold that brings
a turned leaf back (without it a leaf turns freely about its petiole row), and flutter only where
the wind reaches, growing with its push, none in the paper's model. (The kernels against their
references: tests/test_stages.py.)"""
import numpy as np
import pytest

from clsway.measure import flutter_angles, leaf_frames
from clsway.stages import leaves
from clsway.stages.leaves import flutter_table
from conftest import RUNTIMES
from sim_helpers import IDENTITY, small_sim


def test_the_flutter_signal_is_unit_rms_in_its_band_and_seeded():
    dt = 1 / 96
    table = flutter_table(dt, (1.0, 6.0), seed=3)
    assert len(table) * dt >= leaves.FLUTTER_PERIOD and len(table) & (len(table) - 1) == 0
    assert abs(float(np.sqrt(np.mean(table.astype(np.float64) ** 2))) - 1) < 1e-3
    power = np.abs(np.fft.rfft(table.astype(np.float64))) ** 2
    f = np.fft.rfftfreq(len(table), dt)
    assert power[(f >= 1.0) & (f <= 6.0)].sum() > 0.9 * power.sum()
    assert np.array_equal(table, flutter_table(dt, (1.0, 6.0), seed=3))
    assert not np.array_equal(table, flutter_table(dt, (1.0, 6.0), seed=4))


def turned_leaves(device, hold: float, degrees: float = 20.0):
    """A still tree (identity bones) whose leaves are all turned about their petiole rows; returns
    (sim, rows) with the state set, velocities zero."""
    sim = small_sim("improved", device=device, hold=hold, strain_limit=0.0)
    s, topo = sim.state, sim.topology
    bones = np.tile(IDENTITY, (sim.dims["bones"], 1))
    s.write("bone_matrix", bones)
    s.write("bone_matrix", bones, back=True)
    rows = leaf_frames(sim)
    petiole, _, _ = rows
    x = topo.leaf_rest_positions.astype(np.float64).copy()
    leaf = topo.leaf_vertex_leaf
    a, b = x[petiole[:, 0]], x[petiole[:, -1]]
    axis = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    k = axis[leaf]
    r = x - a[leaf]
    t = np.radians(degrees)
    turned = r * np.cos(t) + np.cross(k, r) * np.sin(t) + k * (k * r).sum(1, keepdims=True) * (1 - np.cos(t))
    s.write("leaf_vertex_pos", (a[leaf] + turned).astype(np.float32))
    s.write("leaf_vertex_vel", np.zeros_like(x, np.float32))
    s.write("leaf_driver", -np.ones(sim.dims["leaves"], np.int32))
    s.zero("leaf_drive")
    return sim, rows


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_a_turned_leaf_swings_back_with_the_hold_and_stays_turned_without(device):
    """Every leaf turned 20 degrees about its petiole row: its springs keep its shape, not its
    angle (a rigid turn about that row stretches none of them), so without the hold it stays
    turned; with leaves.hold = 250 it swings back at about sqrt(250) / 2 pi = 2.5 Hz, damped."""
    bends = {}
    for hold in (0.0, 250.0):
        sim, rows = turned_leaves(device, hold)
        series = []
        for _ in range(96):  # one second
            leaves.integrate(sim.model, sim.params, sim.state)
            bend, _ = flutter_angles(sim, sim.state.host("leaf_vertex_pos"), rows)
            series.append(np.degrees(np.median(bend)))
        bends[hold] = np.array(series)
    assert bends[0.0][-1] > 15.0  # the zero-energy turn the hold is there for
    held = bends[250.0]
    assert held[-1] < 5.0 and held.min() < 5.0
    # it swings back through rest (the angle is unsigned: minima twice a period)
    minima = np.flatnonzero((held[1:-1] < held[:-2]) & (held[1:-1] <= held[2:])) + 1
    assert len(minima) >= 2
    period = 2 * np.median(np.diff(minima)) / 96
    assert 0.7 / 2.5 < period < 1.4 / 2.5, period


@pytest.mark.parametrize("device", RUNTIMES, ids=[r.description for r in RUNTIMES])
def test_flutter_comes_with_the_wind_push_and_saturates(device):
    """leaves_drive on a tree whose voxel particles are pushed: a leaf's flap grows with the push
    on its particle, linearly at first and towards leaves.flutter_max; none where nothing pushes,
    and none in the paper's model."""
    for fidelity in ("improved", "paper"):
        sim = small_sim(fidelity, device=device, wind=True)
        m, s = sim.model, sim.state
        P = sim.dims["particles"]
        push = np.zeros((P, 3), np.float32)
        half = P // 2
        push[:half, 0] = np.linspace(0.0, 400.0, half)  # half the particles pushed, up to 400 m/s^2
        s.write("particle_force_big", push)
        leaves.drive(m, sim.params, s, 500)
        flap = np.linalg.norm(s.host("leaf_flutter"), axis=1)
        topo = sim.topology
        petiole_particle = topo.leaf_vertex_particle[np.flatnonzero(topo.leaf_vertex_petiole == 1)]
        first = petiole_particle.reshape(len(flap), -1)[:, 0]
        if fidelity == "paper":
            assert not flap.any()
            continue
        p = np.linalg.norm(push[first], axis=1)
        assert not flap[p == 0].any() and np.count_nonzero(flap[p > 0]) > 0.95 * np.count_nonzero(p > 0)
        g, ceiling = sim.params.leaf_flutter_gain, sim.params.leaf_flutter_max
        table = m.host("flutter_table")
        signal = np.abs(flap / np.where(p > 0, g * p / (1 + g * p / ceiling), 1.0))
        # each leaf's |sample| of the unit signal: its spread is the table's
        hit = p > 0
        assert 0.6 < np.sqrt(np.mean(signal[hit] ** 2)) < 1.4
        assert signal[hit].max() <= np.abs(table).max() * (1 + 1e-4)
        assert flap.max() < ceiling * np.abs(table).max()
        # the crown's push: every leaf of a pushed tree flutters, the sheltered ones too
        from clsway.constants import TREE_PUSH_QUANTUM
        s.write("particle_force_big", np.zeros_like(push))
        s.write("tree_push", np.array([int(20.0 * P * TREE_PUSH_QUANTUM)], np.int32))  # a mean push of 20 m/s^2
        leaves.drive(m, sim.params, s, 500)
        crown = np.linalg.norm(s.host("leaf_flutter"), axis=1)
        drive = g * sim.params.leaf_flutter_crown * 20.0
        expected = drive / (1 + drive / ceiling) * np.abs(table).max()
        assert np.count_nonzero(crown) == len(crown) and crown.max() <= expected * (1 + 1e-4)
