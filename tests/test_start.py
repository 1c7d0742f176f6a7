"""A start that cannot explode (docs/method.md, "The start"): the relax settles whatever the
forcing of the moment, the small shipped scenes simulate 96 frames from their start with the start's
keys turned to their corners, and nothing the loader accepts runs away. The whole cross over
every shipped scene is bench/stability.py's table."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import clsway
from clsway.model import Params
from clsway.errors import SceneError
from clsway.measure import START_GUSTS, START_SPEEDS, start_stability, start_variants
from clsway.scene import WindSpec, WindStageSpec
from clsway.stages import lattice
from sim_helpers import small_sim

from conftest import ROOT

STRAIN_P99_LIMIT = 0.05  # the issue's: a leaf edge stretched or squeezed by 5% reads as torn
FRAMES = 96


def test_relax_settles_under_strong_gusts():
    """Gusts of 4 m/s^2 held (the forcing's equilibrium squeezes some links to half their length,
    where they are 4x stiffer): the relax converges on what 600 iterations reach (median error
    1/9 of the displacement after 60 iterations, 1/130 after 120, measured), and stepped on from
    there at the scene's damping nothing runs. Polyak's step (the relax before, the fastest mode at
    omega dt 1.93) left particles 4.7 m from rest here after 60."""
    sim = small_sim(gust=4.0)
    m, p, s = sim.model, sim.params, sim.state
    rest = m.host("particle_rest").astype(np.float64)
    lattice.relax(m, p, s, 600)
    settled = s.host("particle_pos").astype(np.float64)
    far = np.linalg.norm(settled - rest, axis=1)
    assert 0.1 < np.median(far) and far.max() < 1.5  # the gusts over k_tether 10: decimetres
    error = {}
    for iterations in (60, 120):
        s.write("particle_pos", rest.astype(np.float32))
        lattice.relax(m, p, s, iterations)
        error[iterations] = np.linalg.norm(s.host("particle_pos") - settled, axis=1)
    assert np.median(error[60]) < 0.2 * np.median(far) and np.percentile(error[60], 99) < 0.1, np.percentile(error[60], [50, 99])
    assert np.median(error[120]) < np.median(error[60]) / 5 and error[120].max() < 0.25
    for _ in range(2 * sim.scene.time.substeps):
        lattice.integrate(m, p, s)
    assert np.abs(s.host("particle_vel")).max() < 5.0  # m/s


def test_relax_step_holds_the_stability_bound():
    """The relax's fastest mode at omega dt = 1.5 (unstable at 2), its damping at most the whole
    velocity a step, also where the tether dwarfs the links."""
    for k_link, k_tether in ((400.0, 10.0), (1.0, 1e4), (2000.0, 0.5)):
        step, damping = lattice.relax_schedule(Params(lattice_k_link=k_link, lattice_k_tether=k_tether))
        assert math.isclose(step * math.sqrt(17.3 * k_link + k_tether), 1.5, rel_tol=1e-9)
        assert 0 < damping * step <= 1.0
    step, damping = lattice.relax_schedule(Params(lattice_k_link=400.0, lattice_k_tether=10.0))
    # the tether's mode, x'' = -k_t x - c x', critically damped: its two roots meet (c^2 = 4 k_t)
    assert damping ** 2 == pytest.approx(4 * 10.0)


# single_tree (no wind) with the relax and without; touching_crowns at its hardest corner alone (no
# wind-in, the relax, the strongest wind: 60-80 s on two cores). The whole cross of every shipped
# scene is bench/stability.py's.
HARDEST = {"wind_in": 0.0, "settle_iterations": 60, "gust": START_GUSTS[-1], "speed": START_SPEEDS[-1]}
CASES = [(name, ",".join(f"{k}={v}" for k, v in label.items()), s) for name in ("single_tree", "touching_crowns")
         for label, s in start_variants(clsway.load_scene(ROOT / "scenes" / f"{name}.toml"), corners=True)
         if name == "single_tree" or label == HARDEST]
assert len(CASES) == 3, [c[:2] for c in CASES]  # a renamed key or a new default must not drop a case silently


@pytest.mark.parametrize("name,label,scene", CASES, ids=[f"{n}:{lab}" for n, lab, _ in CASES])
def test_shipped_small_scenes_start_without_exploding(name, label, scene):
    """96 frames from the start: no watchdog trip, leaf strain p99 within 5% in every frame
    (touching_crowns: its first tree, the one the wind enters by; trees move on their own)."""
    r = start_stability(scene, FRAMES, trees=[0] if name == "touching_crowns" else None)
    assert r["tripped"] is None, r["tripped"]
    assert r["frames"] == FRAMES
    assert r["strain_p99"] <= STRAIN_P99_LIMIT, r


@st.composite
def bounded_scenes(draw):
    trees = draw(st.sampled_from(["conifer", "broadleaf"]))
    wind = draw(st.booleans())
    scene = clsway.Scene(
        scene=clsway.SceneInfo(seed=draw(st.integers(0, 99))),
        trees=[clsway.TreeSpec(preset=trees, height=draw(st.floats(3.0, 6.0)))],
        forest=clsway.ForestSpec(count=2, positions=((-3.0, 0.0), (3.0, 0.0))),
        time=clsway.TimeSpec(preroll=draw(st.sampled_from([0.0, 0.5])), settle=draw(st.sampled_from([0.0, 1.0])),
                             wind_in=draw(st.sampled_from([0.0, 0.5, 2.0]))),
        lattice=clsway.LatticeSpec(k_link=draw(st.floats(50.0, 900.0)), k_tether=draw(st.floats(0.0, 40.0)),
                                   damping=draw(st.floats(0.0, 20.0)),
                                   settle_iterations=draw(st.sampled_from([0, 20, 60, 200]))),
        noise=clsway.NoiseSpec(amplitude=draw(st.floats(0.0, 8.0)), gust_amplitude=draw(st.floats(0.0, 4.0)),
                               gust_size=draw(st.floats(1.0, 4.0))),
        wind=[WindSpec(points=[(-12, 2.5, -1), (12, 3.0, 1)], speed=draw(st.floats(1.0, 14.0)),
                       gust=draw(st.floats(0.0, 0.9)), coupling=draw(st.floats(0.0, 0.3)), width=2.0,
                       stages=[WindStageSpec(births=60, lifetime=5.0),
                               WindStageSpec(births=2, split_age=0.3, cone=15.0, lifetime=1.0)])] if wind else [])
    return scene


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(bounded_scenes())
def test_nothing_the_loader_accepts_explodes(scene):
    """Random small scenes, each key within what the loader accepts and a field user turns: the
    start and the first frames run without a watchdog trip (or the loader refuses the scene, naming
    its keys, before any work)."""
    try:
        scene.validate()
    except SceneError as exc:
        assert "lattice." in str(exc) or "bones." in str(exc), exc
        return
    r = start_stability(scene, 12)
    assert r["tripped"] is None, (r["tripped"], scene)
    assert r["max_speed_lattice"] < 20.0, r


def test_the_loader_refuses_damping_that_overshoots():
    """Explicit damping c takes c dt of the velocity a step: past 1 it reverses the motion, past 2 it
    grows; the loader names the key and the step, before any work."""
    with pytest.raises(SceneError, match=r"lattice\.damping.*time\.substeps"):
        clsway.Scene(lattice=clsway.LatticeSpec(damping=80.0)).validate()
    with pytest.raises(SceneError, match=r"bones\.damping"):
        clsway.Scene(bones=clsway.BoneSpec(damping=80.0)).validate()
    clsway.Scene(lattice=clsway.LatticeSpec(damping=70.0)).validate()  # 70 / 72 steps a second: within
