"""The lattice stage: kernel vs reference, and the physics of Pf_m (SPEC §5)."""
import numpy as np
import pytest

from clsway import ops
from clsway.lattice import box_lattice
from clsway.reference import lattice as ref

DT = 1 / 96


class OneTree:
    """A lattice as the simulation lays it out (one tree), stepped by the kernel."""

    def __init__(self, rt, lattice, k_link=400.0, k_tether=0.0, damping=1.0, amplitude=0.0):
        self.rt, self.lat = rt, lattice
        P = lattice.particle_count
        self.P = P
        self.params = dict(k_link=k_link, k_tether=k_tether, damping=damping, noise_amplitude=amplitude)
        self.host = dict(particle_tree=np.zeros(P, np.int32), tree_particle_start=np.zeros(1, np.int32),
                         tree_template_particle_start=np.zeros(1, np.int32),
                         template_neighbors=lattice.particle_neighbors,
                         template_pinned=lattice.particle_pinned, particle_rest=lattice.particle_rest)
        self.dev = {k: rt.to_device(v) for k, v in self.host.items()}
        self.noise = rt.to_device(np.zeros((P, 3), np.float32))
        self.gust_amplitude = 0.0
        self.gust = {"start": rt.to_device(np.zeros(1, np.int32)), "node": rt.to_device(np.zeros(8 * P, np.int32)),
                     "weight": rt.to_device(np.zeros(8 * P, np.float32)), "value": rt.to_device(np.zeros(3, np.float32))}
        self.big = rt.to_device(np.zeros((P, 3), np.float32))
        self.pos = [rt.to_device(lattice.particle_rest.copy()), rt.empty(P * 12)]
        self.vel = [rt.to_device(np.zeros((P, 3), np.float32)), rt.empty(P * 12)]
        self.acc = rt.empty(P * 12)

    def set_state(self, pos, vel):
        self.pos[0] = self.rt.to_device(np.asarray(pos, np.float32))
        self.vel[0] = self.rt.to_device(np.asarray(vel, np.float32))

    def step(self):
        d = self.dev
        g = self.gust
        ops.lattice_integrate(self.rt, self.P, DT, self.params["k_link"], self.params["k_tether"], self.params["damping"],
                              self.params["noise_amplitude"], self.gust_amplitude, d["particle_tree"],
                              d["tree_particle_start"], d["tree_template_particle_start"], d["template_neighbors"],
                              d["template_pinned"], d["particle_rest"], self.noise, g["start"], g["node"], g["weight"],
                              g["value"], self.big,
                              self.pos[0], self.vel[0], self.pos[1], self.vel[1], self.acc)
        self.pos.reverse()
        self.vel.reverse()

    def state(self):
        get = lambda b: self.rt.to_host(b, (self.P, 3), np.float32)
        return get(self.pos[0]), get(self.vel[0])

    def energy(self, pos, vel):
        h = self.host
        return ref.energy(self.params["k_link"], self.params["k_tether"], h["particle_tree"], h["tree_particle_start"],
                          h["tree_template_particle_start"], h["template_neighbors"], h["template_pinned"],
                          h["particle_rest"], pos, vel, dt=DT)


def test_kernel_matches_reference(rt):
    """Seeded random displacements, velocities, noise and wind on a sparse tree lattice; f32
    kernel vs f64 reference: atol 1e-4 of positions (m) and 2e-2 of accelerations (m/s^2, whose
    largest terms are k_link * h ~ 50)."""
    from clsway.lattice import build_lattice
    from clsway.trees import generate
    lat = build_lattice(generate("conifer", seed=1), voxel_size=0.5)
    sim = OneTree(rt, lat, k_link=400, k_tether=4, damping=1.5, amplitude=0.7)
    rng = np.random.default_rng(9)
    P = lat.particle_count
    pos = lat.particle_rest + rng.normal(scale=0.05, size=(P, 3)).astype(np.float32)
    vel = rng.normal(scale=0.3, size=(P, 3)).astype(np.float32)
    noise = rng.normal(size=(P, 3)).astype(np.float32)
    big = rng.normal(scale=2.0, size=(P, 3)).astype(np.float32)
    sim.set_state(pos, vel)
    sim.noise, sim.big = rt.to_device(noise), rt.to_device(big)
    from clsway.lattice import gust_grid
    node, weight, G = gust_grid(lat, 1.5)
    gust = rng.normal(size=(G, 3)).astype(np.float32)
    sim.gust_amplitude = 1.3
    sim.gust = {"start": rt.to_device(np.zeros(1, np.int32)), "node": rt.to_device(node), "weight": rt.to_device(weight),
                "value": rt.to_device(gust)}
    sim.step()
    got_pos, got_vel = sim.state()
    got_acc = rt.to_host(sim.acc, (P, 3), np.float32)
    h = sim.host
    want = ref.lattice_integrate(DT, 400, 4, 1.5, 0.7, 1.3, h["particle_tree"], h["tree_particle_start"],
                                 h["tree_template_particle_start"], h["template_neighbors"],
                                 h["template_pinned"], h["particle_rest"], noise, np.zeros(1, np.int32), node, weight,
                                 gust, big, pos, vel)
    np.testing.assert_allclose(got_acc, want[2], atol=2e-2)
    np.testing.assert_allclose(got_vel, want[1], atol=2e-4)
    np.testing.assert_allclose(got_pos, want[0], atol=1e-4)
    assert np.all(got_pos[lat.particle_pinned == 1] == lat.particle_rest[lat.particle_pinned == 1])


def test_rest_is_an_equilibrium(rt):
    sim = OneTree(rt, box_lattice(3, 4, 3, 0.12), k_tether=4)
    for _ in range(20):
        sim.step()
    pos, vel = sim.state()
    # Rest lengths come from the same float32 rest positions: rest is an exact equilibrium.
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
        acc = rt.to_host(sim.acc, (lat.particle_count, 3), np.float32)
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
        trace.append(sim.state()[0][top, 0].mean() - lat.particle_rest[top, 0].mean())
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
        p, v = sim.state()
        # Semi-implicit Euler's own energy oscillates by O(dt); its shadow energy decays monotonically.
        energies.append(sim.energy(p, v))
    e = np.array(energies)
    assert e[-1] < 0.1 * e[0]
    growth = np.diff(e) / e[:-1]
    assert growth.max() < 1e-6, growth.max()


def test_pinned_base_never_moves(rt):
    lat = box_lattice(2, 3, 2, 0.2)
    sim = OneTree(rt, lat, amplitude=5.0)
    sim.noise = rt.to_device(np.random.default_rng(0).normal(size=(lat.particle_count, 3)).astype(np.float32))
    for _ in range(10):
        sim.step()
    pos, vel = sim.state()
    pinned = lat.particle_pinned == 1
    np.testing.assert_array_equal(pos[pinned], lat.particle_rest[pinned])
    assert np.abs(pos[~pinned] - lat.particle_rest[~pinned]).max() > 1e-3


def test_gust_noise_is_correlated_over_its_grid_and_the_plain_noise_is_not():
    import clsway
    from clsway.sim import Simulation
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(preroll=0.0),
                         noise=clsway.NoiseSpec(amplitude=0.0, gust_amplitude=1.0, gust_size=3.0)).validate()
    sim = Simulation(scene)
    lat = sim.lattices[0]
    rest = lat.particle_rest
    # Two particles a voxel apart, and two 6 m apart.
    a = int(np.argmin(np.linalg.norm(rest - rest.mean(0), axis=1)))
    near = int(lat.particle_neighbors[a][lat.particle_neighbors[a] >= 0][0])
    far = int(np.argmin(np.abs(np.linalg.norm(rest - rest[a], axis=1) - 6.0)))
    node, w = sim.model["gust_node"], sim.model["gust_weight"]
    series = []
    for step in range(400):
        sim.gust.advance(step)
        g = sim.rt.to_host(sim.gust.d_value, (sim.gusts.count, 3), np.float32)
        series.append(np.einsum("pc,pck->pk", w[[a, near, far]], g[node[[a, near, far]]])[:, 0])
    s = np.diff(np.array(series), axis=0).T  # increments: see test_noise
    assert np.corrcoef(s[0], s[1])[0, 1] > 0.9
    assert abs(np.corrcoef(s[0], s[2])[0, 1]) < 0.3
