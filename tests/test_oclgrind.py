"""Every kernel under Oclgrind's memory checker: an invalid access fails the test.
`make setup` installs oclgrind where it can (root with apt-get); without it these are skipped."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
OCLGRIND = shutil.which("oclgrind")
pytestmark = pytest.mark.skipif(OCLGRIND is None, reason="oclgrind is not installed (apt-get install oclgrind)")


def _run(tmp_path, env_extra=None):
    log = tmp_path / "oclgrind.log"
    env = dict(os.environ, **(env_extra or {}))
    env.pop("CLSWAY_DEVICE", None)  # under Oclgrind its simulator is the only platform
    run = subprocess.run([OCLGRIND, "--log", str(log), sys.executable, str(ROOT / "tests" / "oclgrind" / "smoke.py")],
                         capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    return run, log.read_text() if log.exists() else ""


def test_every_kernel_runs_clean_under_oclgrind(tmp_path):
    run, log = _run(tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "Oclgrind" in run.stdout  # it really ran on the simulator
    assert log.strip() == "", log[:3000]


def test_oclgrind_catches_an_out_of_bounds_read(tmp_path):
    """The check can fail: the same run with one read moved out of bounds is reported."""
    kernels = tmp_path / "kernels"
    shutil.copytree(ROOT / "kernels", kernels)
    source = (kernels / "collide.cl").read_text()
    assert "const float4 p = load4(2 * (size_t)e, cell_wind);" in source
    (kernels / "collide.cl").write_text(source.replace("const float4 p = load4(2 * (size_t)e, cell_wind);", "const float4 p = load4(2 * (size_t)e + 400000, cell_wind);"))
    _, log = _run(tmp_path, {"CLSWAY_KERNEL_DIR": str(kernels)})
    assert "Invalid read" in log and "collide_gather" in log
