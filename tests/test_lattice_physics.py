"""The lattice stage's physics (paper section 3): Pf_m pushes back and pulls, swings back with a
decaying oscillation, conserves (shadow) energy when undamped and loses it when damped; rest is an
exact equilibrium; the base stays pinned. (Kernel against reference: tests/test_stages.py.)"""
import numpy as np
import pytest

from clsway.lattice import block_table, box_lattice
from clsway.model import Model, Params, State, dims
from clsway.reference import lattice as ref
from clsway.stages import lattice as lattice_stage

DT = 1 / 96


class OneTree:
    """A lattice as the simulation lays it out (one tree), stepped by the lattice stage."""

    def __init__(self, backend, lattice, k_link=400.0, k_tether=0.0, damping=1.0, amplitude=0.0):
        self.lat = lattice
        P = lattice.particle_count
        first, present = block_table(lattice.particle_neighbors, backend.lattice_lanes)  # as the kernels will step them
        B = len(first)
        self.dims = dims(trees=1, particles=P, template_particles=P, lattice_blocks=B, template_lattice_blocks=B,
                         noise_taps=1, noise_rank=1)
        self.host = dict(particle_tree=np.zeros(P, np.int32), tree_particle_start=np.array([0, P], np.int32),
                         lattice_block_tree=np.zeros(B, np.int32), tree_lattice_block_start=np.array([0, B], np.int32),
                         tree_template_lattice_block_start=np.zeros(1, np.int32), template_lattice_block_first=first,
                         template_lattice_block_present=present,
                         tree_template_particle_start=np.zeros(1, np.int32),
                         template_particle_neighbors=lattice.particle_neighbors,
                         template_particle_pinned=lattice.particle_pinned, particle_rest=lattice.particle_rest,
                         tree_h=np.array([lattice.h], np.float32))
        self.model = Model.allocate(backend, self.dims, self.host)
        lattice_stage.rest_link(self.model)
        self.state = State.allocate(backend, self.dims, {"particle_pos": lattice.particle_rest})
        self.params = Params(dt=DT, lattice_k_link=k_link, lattice_k_tether=k_tether, lattice_damping=damping,
                             noise_amplitude=amplitude)

    def set_state(self, pos, vel):
        self.state.write("particle_pos", np.asarray(pos, np.float32))
        self.state.write("particle_vel", np.asarray(vel, np.float32))

    def step(self):
        lattice_stage.integrate(self.model, self.params, self.state)

    def positions(self):
        return self.state.host("particle_pos"), self.state.host("particle_vel")

    def accel(self):
        return self.state.host("particle_accel")

    def energy(self, pos, vel):
        h, p = self.host, self.params
        return ref.energy(p.lattice_k_link, p.lattice_k_tether, h["particle_tree"], h["tree_particle_start"],
                          h["tree_template_particle_start"], h["template_particle_neighbors"], h["tree_h"],
                          h["particle_rest"], self.model.host("particle_rest_link"), pos, vel, dt=DT)


@pytest.mark.parametrize("box", [(3, 4, 3), (3, 4, 4)], ids=["whole-blocks", "a-partial-block"])
def test_rest_is_an_equilibrium(rt, box):
    """Whole blocks of the backend's lattice lanes step as vector lanes, a tree's last partial block
    particle by particle: both round as the rest link does (100 particles: a block of 4 at the end)."""
    sim = OneTree(rt, box_lattice(*box, 0.12), k_tether=4)
    for _ in range(20):
        sim.step()
    pos, vel = sim.positions()
    # The nominal rest lengths' round-off on the rest pose is taken off: rest is an exact equilibrium.
    np.testing.assert_array_equal(pos, sim.lat.particle_rest)
    assert np.abs(vel).max() == 0


def test_compressed_voxel_pushes_back_and_stretched_pulls(rt):
    lat = box_lattice(2, 2, 2, 1.0)
    sim = OneTree(rt, lat, damping=0.0)
    top = int(np.flatnonzero((lat.particle_ijk == [1, 2, 1]).all(1))[0])  # centre of the top face
    for shift, sign in ((-0.2, +1), (+0.2, -1)):
        pos = lat.particle_rest.copy()
        pos[top, 1] += shift
        sim.set_state(pos, np.zeros_like(pos))
        sim.step()
        acc = sim.accel()
        assert np.sign(acc[top, 1]) == sign, (shift, acc[top])
        assert abs(acc[top, 0]) < 1e-3 and abs(acc[top, 2]) < 1e-3  # symmetric: straight back


@pytest.mark.parametrize("k_tether, steps", [(0.0, 2400), (10.0, 600)])
def test_swing_back_decaying_oscillation(rt, k_tether, steps):
    """A column bent sideways and released swings back past rest and oscillates, decaying (the
    paper's 揺れ戻し): from Pf_m alone (paper; slow: the explicit step bounds k_link), and with
    the improved fidelity's tether, which sets a sway period of about 2 s."""
    lat = box_lattice(2, 8, 2, 0.12)
    sim = OneTree(rt, lat, k_link=400, k_tether=k_tether, damping=0.3)
    y = lat.particle_ijk[:, 1]
    pos = lat.particle_rest.copy()
    pos[:, 0] += 0.16 * (y / y.max()) ** 2  # a bend, 16 cm at the top
    sim.set_state(pos, np.zeros_like(pos))
    top = y == y.max()
    trace = []
    for _ in range(steps):
        sim.step()
        trace.append(sim.positions()[0][top, 0].mean() - lat.particle_rest[top, 0].mean())
    trace = np.array(trace)
    crossings = np.flatnonzero(np.diff(np.sign(trace)) != 0)
    assert len(crossings) >= 4, f"no swing-back oscillation ({len(crossings)} crossings)"
    peaks = [np.abs(trace[a:b]).max() for a, b in zip(crossings[:-1], crossings[1:])]
    assert all(p1 < p0 for p0, p1 in zip(peaks[:3], peaks[1:4])), peaks  # each swing smaller
    assert peaks[0] < 0.16


def test_energy_never_grows_without_noise(rt):
    """Damped, undriven: the (shadow) energy, kinetic + link + tether potentials, falls step after
    step (to 1e-6 relative)."""
    lat = box_lattice(3, 5, 3, 0.12)
    sim = OneTree(rt, lat, k_link=400, k_tether=4, damping=1.0)
    rng = np.random.default_rng(4)
    pos = lat.particle_rest + rng.normal(scale=0.01, size=(lat.particle_count, 3)).astype(np.float32)
    pos[lat.particle_pinned == 1] = lat.particle_rest[lat.particle_pinned == 1]
    sim.set_state(pos, np.zeros_like(pos))
    energies = []
    for _ in range(300):
        sim.step()
        p, v = sim.positions()
        # Semi-implicit Euler's own energy oscillates by O(dt); its shadow energy decays monotonically.
        energies.append(sim.energy(p, v))
    e = np.array(energies)
    assert e[-1] < 0.1 * e[0]
    growth = np.diff(e) / e[:-1]
    assert growth.max() < 1e-6, growth.max()


def test_pinned_base_never_moves(rt):
    lat = box_lattice(2, 3, 2, 0.2)
    sim = OneTree(rt, lat, amplitude=5.0)
    sim.state.write("noise_value", np.random.default_rng(0).normal(size=(lat.particle_count, 3)).astype(np.float32))
    for _ in range(10):
        sim.step()
    pos, vel = sim.positions()
    pinned = lat.particle_pinned == 1
    np.testing.assert_array_equal(pos[pinned], lat.particle_rest[pinned])
    assert np.abs(pos[~pinned] - lat.particle_rest[~pinned]).max() > 1e-3


def test_gust_noise_is_correlated_over_its_grid_and_the_plain_noise_is_not():
    import clsway
    from clsway.stages import noise
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0),
                         noise=clsway.NoiseSpec(amplitude=0.0, gust_amplitude=1.0, gust_size=3.0)).validate()
    sim = clsway.Simulation(scene)
    lat = sim.build.lattices[0]
    rest = lat.particle_rest
    # Two particles a voxel apart, and two 6 m apart.
    a = int(np.argmin(np.linalg.norm(rest - rest.mean(0), axis=1)))
    near = int(lat.particle_neighbors[a][lat.particle_neighbors[a] >= 0][0])
    far = int(np.argmin(np.abs(np.linalg.norm(rest - rest[a], axis=1) - 6.0)))
    node, w = sim.model.host("template_particle_gust_node"), sim.model.host("template_particle_gust_weight")
    series = []
    for step in range(400):
        noise.advance(sim.model, sim.params, sim.state, step, bank="gust")
        g = sim.state.host("gust_value")
        series.append(np.einsum("pc,pck->pk", w[[a, near, far]], g[node[[a, near, far]]])[:, 0])
    s = np.diff(np.array(series), axis=0).T  # increments: see test_noise
    assert np.corrcoef(s[0], s[1])[0, 1] > 0.9
    assert abs(np.corrcoef(s[0], s[2])[0, 1]) < 0.3


def test_the_link_law_is_the_papers_above_its_firm_strain_and_bounded_below():
    """The paper's push (1 - d) / d and potential d - 1 - ln d from d = LINK_FIRM up; below it the
    push goes on with the slope it has there, so no squeeze makes a link stiffer than
    1 / LINK_FIRM^2 of k_link (what keeps the explicit step within its bound); both continuous."""
    from clsway.constants import LINK_FIRM
    d = np.linspace(0.01, 2.0, 4000)
    push, potential = ref.link_law(d)
    above = d >= LINK_FIRM
    np.testing.assert_allclose(push[above], (1 - d[above]) / d[above], rtol=1e-12)
    np.testing.assert_allclose(potential[above], d[above] - 1 - np.log(d[above]), rtol=1e-12, atol=1e-15)
    assert np.all(push[d < 1] > 0) and np.all(push[d > 1] < 0)  # repulsive squeezed, attractive stretched
    stiffness = -np.diff(push) / np.diff(d)
    assert stiffness.max() <= 1 / LINK_FIRM ** 2 * (1 + 1e-6) and stiffness.min() > 0
    assert push.max() < 1.5  # bounded as d -> 0: (2 - F) / F at F = 0.8
    np.testing.assert_allclose(-np.gradient(potential, d)[1:-1], push[1:-1], atol=1e-3)  # the potential's push
    assert potential.min() >= 0 and abs(potential[np.argmin(np.abs(d - 1))]) < 1e-6


def test_a_squeezed_link_keeps_its_energy_at_the_steps_bound(rt):
    """A particle pushed to a fifth of its distance from a neighbour and released, undamped, at the
    largest k_link the loader accepts at the step: the (shadow) energy stays within 10% and no
    particle outruns it. With the paper's law alone (stiffness k / d^2 = 25 k there) the
    explicit step runs away (measured: 150-200 m/s, the energy 1,934 x)."""
    k_link = (1.5 / DT) ** 2 / 17.3  # the loader's bound: the fastest mode at omega dt = 1.5
    lat = box_lattice(3, 4, 3, 0.12)
    sim = OneTree(rt, lat, k_link=k_link, damping=0.0)
    ijk = lat.particle_ijk
    squeezed = int(np.flatnonzero((ijk == [1, 2, 1]).all(1))[0])
    pos = lat.particle_rest.copy()
    pos[squeezed, 0] += 0.8 * lat.h  # towards its +x neighbour: d = 0.2
    vel = np.zeros_like(pos)
    sim.set_state(pos, vel)
    start = sim.energy(pos, vel)
    h = sim.host  # the kernel's squeezed link against its twin's law (float32 against float64)
    want = ref.link_force(lat.particle_count, k_link, h["particle_tree"], h["tree_particle_start"],
                          h["tree_template_particle_start"], h["template_particle_neighbors"], h["tree_h"],
                          sim.model.host("particle_rest_link"), pos)
    sim.step()
    free = lat.particle_pinned == 0
    np.testing.assert_allclose(sim.accel()[free], want[free], rtol=0, atol=1e-3 * np.abs(want).max())
    sim.set_state(pos, vel)
    energies = []
    for _ in range(400):
        sim.step()
        p, v = sim.positions()
        energies.append(sim.energy(p, v))
        assert np.isfinite(v).all() and np.linalg.norm(v, axis=1).max() <= 1.05 * np.sqrt(2 * start)
    # at omega dt 1.5 the shadow energy keeps to O(dt^2) of a fast mode: 6.5% measured, the paper's law x1934
    assert max(abs(e / start - 1) for e in energies) < 0.1
