"""`clsway bench` runs every stage on the device and in NumPy and reports consistent figures."""
import json

import numpy as np
from click.testing import CliRunner

from clsway import ops
from clsway.cli import main
from clsway.reference.bench import bench_copy

SCENE = """
[time]
preroll = 0.0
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
    out = rt.empty(a.nbytes)
    ops.bench_copy(rt, 1000, rt.to_device(a), out)
    np.testing.assert_array_equal(rt.to_host(out, (1000, 4), np.float32), bench_copy(a))


def test_bench_reports_every_stage_side_by_side(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENE)
    result = CliRunner().invoke(main, ["bench", str(path), "--trees", "1", "--steps", "2", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output.strip().splitlines()[-1])
    assert data["bandwidth_gb_s"] > 0.1
    (entry,) = data["counts"]
    stages = {r["stage"]: r for r in entry["stages"]}
    assert set(stages) == {"noise_advance", "wind_emit_advance", "collide_bin", "collide_gather", "lattice_integrate",
                           "branches_drive", "branches_solve", "branches_skin", "leaves_drive", "leaves_integrate"}
    for r in stages.values():
        assert r["ms_per_step"] > 0 and r["bytes_per_step"] > 0 and r["numpy_ms_per_step"] > 0
        assert 0 < r["bandwidth_fraction"] < 5
    assert abs(sum(r["ms_per_step"] for r in stages.values()) - entry["ms_per_step"]) < 0.05 * entry["ms_per_step"] + 0.1
    bad = CliRunner().invoke(main, ["bench", str(path), "--trees", "0"])
    assert bad.exit_code == 2 and "--trees" in bad.output
