"""`clsway bench` runs every stage on the device and on the NumPy backend, from the same state,
and reports figures that are consistent with each other and with the device."""
import json
from pathlib import Path

import numpy as np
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


def test_multiply_add_peak_is_not_wrong_by_orders_of_magnitude(rt):
    """At least a scalar multiply-add every ten nanoseconds (a tenth of a 1 GHz core without
    vector units: the other test worker may hold both cores; this machine measures 52 GFLOP/s),
    so that the floors it gives are not inflated by a peak measured wrong by orders of magnitude."""
    assert fma_peak(rt, items=1 << 10, rounds=256, repeats=2) > 0.2


def test_bench_reports_every_stage_side_by_side(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENE)
    result = CliRunner().invoke(main, ["bench", str(path), "--trees", "1", "--steps", "2", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output.strip().splitlines()[-1])
    # two separate timings on a shared machine: the cache-resident copy is not slower than the
    # DRAM one beyond their noise (a fresh-clone CI run measured 14.0 against 15.5 GB/s; the
    # other test worker may load the cores during either timing)
    assert data["cache_bandwidth_gb_s"] >= 0.5 * data["bandwidth_gb_s"] and data["bandwidth_gb_s"] > 0.1
    (entry,) = data["counts"]
    stages = {r["stage"]: r for r in entry["stages"]}
    assert set(stages) == {"noise_advance", "wind_emit_advance", "collide_bin", "collide_gather", "lattice_integrate",
                           "branches_drive", "branches_solve", "branches_skin", "leaves_drive", "leaves_integrate"}
    fastest = data["cache_bandwidth_gb_s"] * 1e9
    for r in stages.values():
        assert r["ms_per_step"] > 0 and r["bytes_per_step"] > 0 and r["numpy_ms_per_step"] > 0
        # bytes a stage must move, at the rate it ran, cannot beat the device's fastest copy by
        # much (a read-heavy kernel may be up to twice as fast as a copy): a byte count that
        # overcounts would
        assert r["bytes_per_step"] / (r["ms_per_step"] / 1000) < 2 * fastest, r
        rate = r["bytes_per_step"] / (r["ms_per_step"] / 1000) / (data["bandwidth_gb_s"] * 1e9)
        assert abs(r["bandwidth_fraction"] - rate) < 0.01 * rate + 0.002  # (ms are rounded to the microsecond)
        # the floor is the nearer of bytes at the bandwidth and flops at the peak, and a stage
        # cannot run faster than it by much (the same allowance as for the bytes)
        floor = max(r["bytes_per_step"] / (data["bandwidth_gb_s"] * 1e9), r["flops_per_step"] / (data["fma_peak_gflop_s"] * 1e9))
        assert abs(r["floor_ms"] - 1000 * floor) < 1e-3 + 1e-3 * 1000 * floor, r
        assert r["floor_fraction"] < 2.0, r
    assert stages["lattice_integrate"]["flops_per_step"] == entry["particles"] * (26 * 18 + 42)
    assert stages["leaves_integrate"]["flops_per_step"] > 0 and stages["noise_advance"]["flops_per_step"] == 0
    assert abs(sum(r["share_of_step"] for r in stages.values()) - 1.0) < 0.01
    assert abs(sum(r["ms_per_step"] for r in stages.values()) - entry["ms_per_step"]) < 0.05 * entry["ms_per_step"] + 0.1
    # the NumPy rows did the same work: one step of each from the same state gives the same state
    agree = entry["numpy_agreement"]
    assert agree["particle_pos"] < 1e-5 and agree["leaf_vertex_pos"] < 1e-4 and agree["tip_pos"] < 1e-3
    assert agree["particle_force_big"] < 1e-3
    # the floors over a default run of the scene as written (its start-up, then its frames)
    from clsway.bench import run_steps
    scene = clsway.load_scene(path)
    assert entry["run_steps"] == run_steps(scene) >= len(scene.frame_list) * scene.time.substeps
    assert abs(entry["run_floor_s"] - entry["run_steps"] * sum(r["floor_ms"] for r in stages.values()) / 1000) < 0.1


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
