"""The wheel, installed into a fresh virtual environment away from the checkout, simulates and
renders a scene copied out of scenes/: what a user of the released package runs, its kernels and
clsway.render (render/ on disk) found inside the installed package."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _source_copy(folder: Path) -> Path:
    """The checkout's files as git sees them (edits not yet committed included), without its
    build/ and egg-info: setuptools builds in the source folder and would ship a module left in
    a stale build/lib, or race another build there."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.decode().split("\0")
    for name in filter(None, listed):
        if (ROOT / name).is_file():  # a file deleted but not yet staged is still listed
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, folder / name)
    return folder


def _run(args, cwd, timeout=300):
    done = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)
    assert done.returncode == 0, f"{args}:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def test_an_installed_wheel_simulates_and_renders_a_shipped_scene(tmp_path):
    wheels = tmp_path / "wheels"
    source = _source_copy(tmp_path / "source")
    # in isolation, as a user's pip builds it: the setuptools pyproject.toml asks for comes from the index
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(source)],
                           cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False)
    if build.returncode and "satisfies the requirement setuptools" in build.stderr:
        pytest.skip(f"the wheel cannot be built here: no index offers the build's setuptools ({build.stderr.strip()[-300:]})")
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = wheels.glob("clsway-*.whl")
    # the dependencies come from the environment running the tests (no index here), clsway itself only from the wheel
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", venv], tmp_path)
    python, clsway = venv / "bin" / "python", venv / "bin" / "clsway"
    (site,) = (venv / "lib").glob("python*/site-packages")
    (site / "outer.pth").write_text("".join(f"{p}\n" for p in sys.path if p.endswith("site-packages")))
    _run([python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--force-reinstall", wheel], tmp_path)

    work = tmp_path / "shot"
    work.mkdir()
    scene = work / "single_tree.toml"
    shutil.copy(ROOT / "scenes" / "single_tree.toml", scene)
    where = _run([python, "-c", "import clsway, clsway.kernel_source as k; print(clsway.__file__); print(k.kernel_dir())"], work)
    module, kernels = map(Path, where.split())
    assert module.is_relative_to(site) and kernels.is_relative_to(site), (module, kernels)

    _run([clsway, "simulate", scene, "-o", work / "cache", "--frames", "1-2"], work)
    _run([clsway, "render", scene, "--cache", work / "cache", "--frames", "1-2", "--resolution", "32x18", "--spp", "1",
          "--aovs", "none", "--quiet", "-o", work / "out" / "tree.####.exr"], work)
    assert sorted(p.name for p in (work / "out").glob("*.exr")) == ["tree.0001.exr", "tree.0002.exr"]
    assert all(p.stat().st_size > 0 for p in (work / "out").glob("*.exr"))
