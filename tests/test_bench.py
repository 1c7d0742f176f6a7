"""`clsway bench` runs every stage on the device and on the NumPy backend, from the same state,
and reports figures that are consistent with each other and with the device."""
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import clsway
from clsway.backend import NumpyBackend
from clsway.cli import main
from clsway.stages.bench import copy, fma, fma_peak

ROOT = Path(__file__).resolve().parent.parent

SCENE = """
[time]
preroll = 0.0
settle = 0.0
wind_in = 0.0
[trees]
preset = "conifer"
[forest]
count = 1
area = [20, 20]
[noise]
gust_amplitude = 1.0
[[wind]]
points = [[-8, 5, 0], [8, 5, 0]]
[[wind.stages]]
births = 30
lifetime = 3.0
"""


def test_bench_copy_matches_reference(rt):
    a = np.random.default_rng(0).normal(size=(1000, 4)).astype(np.float32)
    out = []
    for backend in (rt, NumpyBackend()):
        dst = backend.zeros((1000, 4), np.float32)
        copy(backend, 1000, backend.upload(a), dst)
        out.append(backend.download(dst, (1000, 4), np.float32))
    np.testing.assert_array_equal(out[0], a)
    np.testing.assert_array_equal(out[1], a)


def test_bench_fma_matches_reference(rt):
    """The FMA chains the arithmetic peak is timed on compute what their float64 reference does
    (unfused float32 against float64: within float32 round-off over 50 rounds)."""
    out = []
    for backend in (rt, NumpyBackend()):
        dst = backend.zeros((100, 16), np.float32)
        fma(backend, 100, 50, dst)
        out.append(backend.download(dst, (100, 16), np.float32))
    assert np.ptp(out[1][7]) == 0 and out[1][7, 0] != out[1][8, 0]  # lanes alike, items apart
    np.testing.assert_allclose(out[0], out[1], rtol=2e-6)


def test_multiply_add_peak_is_what_a_cpu_core_can_do(rt, monkeypatch):
    """The peak, timed in the process's CPU seconds instead of wall seconds (so that the other
    processes on a shared machine do not move it), lies between half a multiply-add a vector lane
    a cycle (PoCL runs the float16 chains on the vector units) and four a lane a cycle at half
    again the clock the device reports (two multiplies and two adds a cycle, as on AMD Zen 5, at
    boost): the floors it gives are wrong neither way by a factor. This machine: 140 GFLOP per
    CPU second, 54 flops a cycle of 2.6 GHz at 16 lanes."""
    import time
    import types

    import pyopencl as cl

    from clsway.stages import bench
    device = rt.device
    if not device.type & cl.device_type.CPU:
        pytest.skip(f"{rt.description}: a GPU's CPU time is not its work, nor its lanes per compute unit reported")
    lanes, hertz = device.native_vector_width_float, device.max_clock_frequency * 1e6
    assert lanes >= 1 and hertz > 0, (lanes, hertz)
    monkeypatch.setattr(bench, "time", types.SimpleNamespace(perf_counter=time.process_time))
    per_cpu_second = fma_peak(rt, items=1 << 12, rounds=512, repeats=3) * 1e9
    assert 0.5 * lanes * hertz < per_cpu_second < 4 * lanes * 1.5 * hertz, (per_cpu_second / 1e9, lanes, hertz / 1e9)


def test_bench_reports_every_stage_side_by_side(tmp_path):
    """Each figure is checked against what the device can do, or against the same figure at
    another tree count, never against the formula that made it."""
    path = tmp_path / "s.toml"
    path.write_text(SCENE)
    result = CliRunner().invoke(main, ["bench", str(path), "--trees", "1,2", "--steps", "2", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output.strip().splitlines()[-1])
    # two separate timings on a shared machine: the cache-resident copy is not slower than the
    # DRAM one beyond their noise (a fresh-clone CI run measured 14.0 against 15.5 GB/s; the
    # other test worker may load the cores during either timing)
    assert data["cache_bandwidth_gb_s"] >= 0.5 * data["bandwidth_gb_s"] and data["bandwidth_gb_s"] > 0.1
    one, two = data["counts"]
    stages = {r["stage"]: r for r in one["stages"]}
    assert set(stages) == {"noise_advance", "wind_emit_advance", "collide_bin", "collide_gather", "lattice_integrate",
                           "branches_drive", "branches_solve", "branches_skin", "leaves_drive", "leaves_integrate"}
    fastest, peak = data["cache_bandwidth_gb_s"] * 1e9, data["fma_peak_gflop_s"] * 1e9
    for r in stages.values():
        seconds = r["ms_per_step"] / 1000
        assert seconds > 0 and r["bytes_per_step"] > 0 and r["numpy_ms_per_step"] > 0
        # the bytes a stage must move and the flops it must do, at the rate it ran, cannot beat
        # the device's fastest copy or its measured peak by much (a read-heavy kernel may run up
        # to twice as fast as a copy): a count that overcounts would
        assert r["bytes_per_step"] / seconds < 2 * fastest, r
        assert r["flops_per_step"] / seconds < 2 * peak, r
        # the floor is at least each of its bounds (ms rounded to the microsecond), and no stage beats it by much
        assert r["floor_ms"] >= 1000 * max(r["bytes_per_step"] / (data["bandwidth_gb_s"] * 1e9),
                                           r["flops_per_step"] / peak) - 1e-3, r
        assert r["floor_ms"] < 2.0 * r["ms_per_step"], r
    # the arithmetic-bound stages declare work per particle and per leaf vertex: twice the trees, twice the flops
    twice = {r["stage"]: r for r in two["stages"]}
    assert two["particles"] == 2 * one["particles"] and two["leaf_vertices"] == 2 * one["leaf_vertices"]
    for stage in ("lattice_integrate", "leaves_integrate"):
        assert stages[stage]["flops_per_step"] > 0 and twice[stage]["flops_per_step"] == 2 * stages[stage]["flops_per_step"]
    assert stages["noise_advance"]["flops_per_step"] == 0
    assert abs(sum(r["share_of_step"] for r in stages.values()) - 1.0) < 0.01
    assert abs(sum(r["ms_per_step"] for r in stages.values()) - one["ms_per_step"]) < 0.05 * one["ms_per_step"] + 0.1
    # the NumPy rows did the same work: one step of each from the same state gives the same state
    agree = one["numpy_agreement"]
    assert agree["particle_pos"] < 1e-5 and agree["leaf_vertex_pos"] < 1e-4 and agree["tip_pos"] < 1e-3
    assert agree["particle_force_big"] < 1e-3
    # a default run of the scene (no start-up in it: the default 48 frames of 3 steps), whose
    # floors add up to no more than its steps take, by the same allowance
    assert one["run_steps"] == 48 * 3
    assert 0 < one["run_floor_s"] < 2.0 * one["run_steps_s"]


def test_a_default_run_counts_its_start_up():
    """paper_forest: wind-in 2 s, preroll 1 s (the settle within it), 300 frames, at 72 steps a second."""
    from clsway.bench import run_steps
    scene = clsway.load_scene(ROOT / "scenes" / "paper_forest.toml")
    assert run_steps(scene) == 144 + 72 + 300 * 3
    scene.scene.fidelity = "paper"  # the paper's start: the preroll only
    assert run_steps(scene.validate()) == 72 + 900


def test_bench_rejects_bad_counts(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENE)
    bad = CliRunner().invoke(main, ["bench", str(path), "--trees", "0"])
    assert bad.exit_code == 2 and "--trees" in bad.output
