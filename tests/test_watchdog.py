"""A NaN, an inf or a runaway speed stops the run, names frame, stage and tree, keeps good frames."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway.sim import Simulation

ROOT = Path(__file__).resolve().parent.parent


def poison_after(monkeypatch, steps: int, field: str, value: float, element: int = 5):
    original = Simulation.step

    def step(self):
        original(self)
        if self.step_count == steps:
            array = self.state.host(field)
            array[element] = value
            self.state.write(field, array)

    monkeypatch.setattr(Simulation, "step", step)


@pytest.fixture
def scene():
    return clsway.Scene(scene=clsway.SceneInfo(name="wd"), trees=[clsway.TreeSpec(preset="conifer")], time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0),
                        forest=clsway.ForestSpec(count=2, area=(20, 20), min_spacing=8)).validate()


def test_nan_names_frame_stage_and_tree_and_keeps_earlier_frames(monkeypatch, scene, tmp_path):
    poison_after(monkeypatch, 8, "leaf_vertex_pos", np.nan, element=-1)  # frame 3 (3 steps a frame), last tree
    with pytest.raises(clsway.SimulationError, match=r"frame 3: stage 'leaves' produced NaN/inf in tree 1"):
        clsway.simulate(scene, tmp_path / "c", frames="1-5", progress=False)
    cache = clsway.open_cache(tmp_path / "c")
    assert cache.frames == [1, 2]
    assert cache.frame(2).leaf_positions.shape[1] == 3


def test_runaway_speed_is_stopped(monkeypatch, scene, tmp_path):
    poison_after(monkeypatch, 3, "particle_vel", 1e4, element=3)  # frame 1's last step
    with pytest.raises(clsway.SimulationError, match=r"frame 1: stage 'lattice' reached 1.73e\+04 m/s in tree 0"):
        list(Simulation(scene).run([1, 2]))


def test_inf_in_the_cli_exits_1_with_the_message(tmp_path):
    # A real blow-up: a leaf stiffness far past what the leaf substeps were sized for, forced by
    # patching the substep count down to one in a child process (the strain limiter off: it would
    # hold the leaves together).
    script = (
        "import clsway, clsway.build as b\n"
        "b.leaf_substeps = lambda *a: 1\n"
        "from clsway.cli import main\n"
        "main()\n")
    scene = tmp_path / "s.toml"
    scene.write_text('[trees]\npreset = "conifer"\n[leaves]\nstiffness = 200000\nstrain_limit = 0.0\n[time]\nframes = "1-6"\n')
    r = subprocess.run([sys.executable, "-c", script, "simulate", str(scene), "-o", str(tmp_path / "out"), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "stage 'leaves'" in r.stderr and "earlier frames are kept" in r.stderr and "Traceback" not in r.stderr


def test_a_scene_too_big_for_the_device_is_refused_before_allocating(monkeypatch):
    from clsway.errors import DeviceError
    from clsway.runtime import Runtime
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="conifer")]).validate()
    sim = clsway.Simulation(scene)
    need = sim.stats["device_memory_estimate"]["total"]
    assert need > 10 * 2**20
    monkeypatch.setattr(Runtime, "memory_limits", lambda self: (need // 2, need))
    with pytest.raises(DeviceError, match=r"needs about .* GiB of device memory .* lower forest.count"):
        clsway.Simulation(scene)


@pytest.mark.parametrize("rows", [1, 1023, 1024, 3001])
def test_device_health_check_matches_reference(rows):
    """The device scan (kernels/watchdog.cl) and its NumPy twin agree to the bit on seeded rows
    with NaN and inf planted in a few, over block edges; the host gets the largest finite row
    norm, the bad-row count and the first bad row."""
    from clsway.backend import NumpyBackend
    from clsway.model import State, dims
    from clsway.runtime import get_runtime
    from clsway.stages import watchdog

    rng = np.random.default_rng(rows)
    value = rng.normal(0, 3, (rows, 3)).astype(np.float32)
    bad_rows = sorted(set(rng.integers(0, rows, 3).tolist())) if rows > 10 else []
    for k, r in enumerate(bad_rows):
        value[r, k % 3] = (np.nan, np.inf, -np.inf)[k % 3]
    results = []
    for backend in (get_runtime(), NumpyBackend()):
        state = State.allocate(backend, dims(particles=rows, watch_blocks=watchdog.blocks(rows)), {"particle_vel": value})
        results.append(watchdog.scan(state, state, "particle_vel", rows))
    device, reference = results
    assert device == reference
    finite = np.isfinite(value).all(1)
    assert device.bad == len(bad_rows) and device.first_bad == (bad_rows[0] if bad_rows else -1)
    assert device.largest == pytest.approx(np.linalg.norm(value[finite], axis=1).max(), rel=1e-6)
