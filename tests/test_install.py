"""The wheel finds its kernels when installed and run from another folder."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_installed_package_finds_kernels(tmp_path):
    target = tmp_path / "site"
    build = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                            "--target", str(target), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-2000:]
    assert (target / "clsway" / "kernels" / "forest.cl").is_file()
    assert (target / "clsway" / "render" / "mitsuba_adapter.py").is_file()  # render/ ships as clsway.render
    script = ("import clsway, clsway.runtime as r, clsway.render; rt = r.get_runtime(); rt.kernel('forest', 'forest_place'); "
              "print(clsway.__file__); print(r.kernel_dir())")
    env = dict(os.environ, PYTHONPATH=str(target))
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    module_file, kernels = run.stdout.split()
    assert module_file.startswith(str(target)) and kernels == str(target / "clsway" / "kernels")
