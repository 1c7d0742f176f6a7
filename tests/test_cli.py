import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def clsway(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "clsway", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


TINY = '[scene]\nname = "tiny"\n[time]\nframes = "1-2"\n[trees]\npreset = "conifer"\n'


def test_devices_lists_the_default():
    r = clsway("devices")
    assert r.returncode == 0, r.stderr
    assert "*" in r.stdout and ("Portable Computing Language" in r.stdout or "NVIDIA" in r.stdout)


def test_simulate_writes_a_cache_with_plain_progress(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    r = clsway("simulate", scene, "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert "Progress: 50%" in r.stderr and "Progress: 100%" in r.stderr
    # the start (preroll, 1 s: 72 steps at 3 substeps) shows its own progress first, not as the frames' (farms parse those)
    assert "Start-up: 100% (72/72 steps" in r.stderr
    assert r.stderr.index("Start-up: 100%") < r.stderr.index("Progress: 50%")
    assert (tmp_path / "out" / "tiles" / "1-of-1" / "frames" / "frame.0002.npz").is_file()


@pytest.mark.parametrize("text, frames, message", [
    ('[trees]\nheight = -1\n', None, "trees.height: must be > 0, got -1"),
    ('[treez]\n', None, "treez: unknown section (did you mean 'trees'?)"),
    (TINY, "3-1", "'--frames': frame range '3-1'"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, text, frames, message):
    scene = tmp_path / "bad.toml"
    scene.write_text(text)
    out = tmp_path / "out"
    args = ["simulate", scene, "-o", out] + (["--frames", frames] if frames else [])
    r = clsway(*args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_missing_scene_file_exits_2(tmp_path):
    r = clsway("simulate", tmp_path / "none.toml", "-o", tmp_path / "out")
    assert r.returncode == 2 and "file not found" in r.stderr
    assert not (tmp_path / "out").exists()


def test_unknown_device_exits_1_with_the_list(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    r = clsway("simulate", scene, "-o", tmp_path / "out", "--device", "nonexistent-gpu")
    assert r.returncode == 1 and "available" in r.stderr and "Traceback" not in r.stderr


def test_keys_prints_the_reference():
    r = clsway("keys")
    assert r.returncode == 0 and "`trees.height`" in r.stdout


def test_info_prints_what_the_scene_holds(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    r = clsway("info", scene)
    assert r.returncode == 0, r.stderr
    assert "1 trees" in r.stdout and "conifer.0" in r.stdout and "voxel particles" in r.stdout
    r = clsway("info", scene, "--json")
    import json
    assert json.loads(r.stdout)["trees"] == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[forest]\ncount = -3\n")
    r = clsway("info", bad)
    assert r.returncode == 2 and "forest.count: must be >= 1, got -3" in r.stderr


def test_a_lattice_too_large_exits_2_naming_the_key(tmp_path):
    scene = tmp_path / "fine.toml"
    scene.write_text('[trees]\npreset = "conifer"\n[lattice]\nvoxel_size = 0.004\n')
    r = clsway("simulate", scene, "-o", tmp_path / "out")
    assert r.returncode == 2 and "lattice.voxel_size" in r.stderr and "Traceback" not in r.stderr


def test_only_clsway_errors_become_exit_codes(tmp_path, monkeypatch):
    """Any other exception is a bug: it keeps its traceback (here, one raised inside the job)."""
    from click.testing import CliRunner

    from clsway import jobs
    from clsway.cli import main
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)

    def bug(*args, **kwargs):
        raise ZeroDivisionError("a bug")
    monkeypatch.setattr(jobs, "simulate", bug)
    result = CliRunner().invoke(main, ["simulate", str(scene), "-o", str(tmp_path / "out")])
    assert isinstance(result.exception, ZeroDivisionError)
    monkeypatch.setattr(jobs, "simulate", lambda *a, **k: (_ for _ in ()).throw(ValueError("also a bug")))
    result = CliRunner().invoke(main, ["simulate", str(scene), "-o", str(tmp_path / "out")])
    assert isinstance(result.exception, ValueError) and result.exit_code == 1


def test_a_bad_output_pattern_exits_2(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    assert clsway("simulate", scene, "-o", tmp_path / "c", "--frames", "1", "--quiet").returncode == 0
    r = clsway("render", scene, "--cache", tmp_path / "c", "-o", tmp_path / "no_hashes.exr", "--frames", "1")
    assert r.returncode == 2 and "needs one run of #" in r.stderr and "Traceback" not in r.stderr
