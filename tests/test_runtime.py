import numpy as np
import pyopencl as cl
import pytest

from clsway import runtime
from clsway.backend import NumpyBackend
from clsway.indexing import start_offsets


def test_devices_found_and_default_is_listed():
    infos = runtime.list_devices()
    assert infos, "no OpenCL device"
    chosen = runtime.select_device()
    assert any(i.name == chosen.name.strip() for i in infos)


def test_device_spec_by_index_and_name(monkeypatch):
    first = runtime.list_devices()[0]
    by_index = runtime.select_device(first.spec)
    assert by_index.name.strip() == first.name
    by_name = runtime.select_device(first.platform.split()[0].lower())
    assert by_name.platform.name.strip() == first.platform
    monkeypatch.setenv("CLSWAY_DEVICE", first.spec)
    assert runtime.select_device().name.strip() == first.name


@pytest.mark.parametrize("spec", ["99", "no-such-platform", "0:no-such-device"])
def test_bad_device_spec_says_what_exists(spec):
    with pytest.raises(runtime.DeviceError) as info:
        runtime.select_device(spec)
    message = str(info.value)
    assert spec in message and ("available" in message or "out of range" in message)


def test_bad_env_spec_names_the_variable(monkeypatch):
    monkeypatch.setenv("CLSWAY_DEVICE", "nonexistent")
    with pytest.raises(runtime.DeviceError, match="CLSWAY_DEVICE"):
        runtime.select_device()


def test_one_runtime_per_device_and_kernels_cached(rt):
    assert runtime.get_runtime(rt.device) is rt
    k1 = rt.kernel("forest", "forest_place")
    k2 = rt.kernel("forest", "forest_place")
    assert k1 is k2 and rt.program("forest") is rt.program("forest")
    assert "-cl-std=CL1.2" in runtime.BUILD_OPTIONS


def test_kernel_build_error_names_the_file_and_its_line(rt, tmp_path, monkeypatch):
    (tmp_path / "common.h").write_text("/* shared */\n#define TWO 2\n")
    (tmp_path / "broken.cl").write_text('#include "common.h"\n\n__kernel void broken_run(__global float *x)\n'
                                        "{\n    x[0] = undefined_name * TWO;\n}\n")
    monkeypatch.setenv("CLSWAY_KERNEL_DIR", str(tmp_path))
    with pytest.raises(runtime.DeviceError, match="broken.cl") as info:
        runtime.Runtime(rt.device).program("broken")
    assert "broken.cl:5:" in str(info.value)  # the line in its own file: common.h pasted in under #line


def test_a_process_builds_from_its_first_read_of_the_kernels(rt, tmp_path, monkeypatch):
    """The kernel folder is read once, whole: a kernel edited under a running job (here between
    the first launch of one stage and the first of another) changes neither the signatures nor
    the programs the job uses."""
    import shutil
    from clsway import kernel_source
    folder = tmp_path / "kernels"
    shutil.copytree(kernel_source.kernel_dir(), folder)
    monkeypatch.setenv("CLSWAY_KERNEL_DIR", str(folder))
    fresh = runtime.Runtime(rt.device)
    before = kernel_source.digests()
    fresh.program("forest")
    text = (folder / "watchdog.cl").read_text()
    (folder / "watchdog.cl").write_text(text.replace("__kernel void watchdog_scan(const int count,",
                                                     "__kernel void watchdog_scan(const int count, const int surprise,"))
    assert kernel_source.digests() == before
    assert "surprise" not in [p.name for p in kernel_source.signature("watchdog", "watchdog_scan").params]
    assert "surprise" not in fresh.program("watchdog").get_info(cl.program_info.SOURCE)


def test_forest_place_matches_reference(rt):
    """Kernel vs NumPy on seeded random input: bit-identical (FP_CONTRACT OFF, same op order)."""
    rng = np.random.default_rng(42)
    T, V = 7, 300
    sizes = rng.integers(1, 80, T)
    args = dict(tree_template_place_start=rng.integers(0, V - 80, T).astype(np.int32),
                tree_place_start=start_offsets(sizes),
                place_tree=np.repeat(np.arange(T, dtype=np.int32), sizes),
                tree_transform=rng.normal(size=(T, 12)).astype(np.float32),
                template_place_pos=rng.normal(scale=5.0, size=(V, 3)).astype(np.float32))
    n = int(sizes.sum())
    out = []
    for backend in (rt, NumpyBackend()):
        place_pos = backend.zeros((n, 3), np.float32)
        backend.launch("forest", "forest_place", n, place_pos=place_pos, **{k: backend.upload(v) for k, v in args.items()})
        out.append(backend.download(place_pos, (n, 3), np.float32))
    np.testing.assert_array_equal(out[0], out[1])
    assert np.abs(out[0]).max() > 1


def test_a_launch_names_what_it_cannot_bind(rt):
    from clsway.backend import BindError
    with pytest.raises(BindError, match="place_tree"):
        rt.launch("forest", "forest_place", 4, place_pos=rt.zeros((4, 3), np.float32))


def test_no_platform_message(monkeypatch):
    def boom():
        raise cl.LogicError("clGetPlatformIDs", cl.status_code.PLATFORM_NOT_FOUND_KHR if hasattr(cl.status_code, "PLATFORM_NOT_FOUND_KHR") else -1001, "no platform")
    monkeypatch.setattr(cl, "get_platforms", boom)
    with pytest.raises(runtime.DeviceError, match="no OpenCL platform found.*pocl-binary-distribution"):
        runtime.list_devices()


def test_every_program_keeps_its_kernels_when_loaded_from_the_cache(tmp_path):
    """Each .cl built in one process and loaded from PoCL's cache in a second still lists its
    kernels: PoCL 3.0 on an AVX-512 host lost them for programs that pass 512-bit vectors
    between functions (common.h, load_lanes)."""
    import os
    import subprocess
    import sys
    script = ("import pyopencl as cl\n"
              "from clsway.runtime import get_runtime\n"
              "from clsway.kernel_source import stages\n"
              "rt = get_runtime(None)\n"
              "print(','.join(s for s in stages() if not rt.program(s).get_info(cl.program_info.KERNEL_NAMES)))\n")
    env = {**os.environ, "POCL_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
            for _ in range(2)]  # the first builds and fills the cache, the second reads it
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
        assert run.stdout.strip() == "", f"programs without kernels: {run.stdout.strip()}"


def test_the_chosen_device_builds_kernels(rt):
    assert runtime.build_failure(rt.device) is None


def test_a_device_that_cannot_build_is_passed_over_with_the_fix(monkeypatch):
    """PyPI's PoCL 3.0 on a CPU its LLVM does not know: every device refuses the probe."""
    monkeypatch.setattr(runtime, "build_failure", lambda device: "error: unknown target CPU 'generic'")
    for call in (runtime.select_device, runtime.all_runtimes):
        with pytest.raises(runtime.DeviceError) as info:
            call()
        message = str(info.value)
        assert "unknown target CPU 'generic'" in message and "pocl-opencl-icd" in message


def test_lattice_lanes_follow_the_environment_then_the_device(monkeypatch):
    """A backend's lanes: CLSWAY_LATTICE_LANES where set, else the device's (1 on a GPU, 8 on a
    CPU), or what its maker asks; fixed for the backend's life, each choice its own Runtime."""
    device = runtime.select_device()
    monkeypatch.setenv("CLSWAY_LATTICE_LANES", "1")
    assert runtime.default_lattice_lanes(device) == 1 and runtime.get_backend("numpy").lattice_lanes == 1
    monkeypatch.setenv("CLSWAY_LATTICE_LANES", "16")
    assert runtime.default_lattice_lanes(device) == 16
    monkeypatch.setenv("CLSWAY_LATTICE_LANES", "4")
    with pytest.raises(runtime.DeviceError, match="CLSWAY_LATTICE_LANES='4': must be one of 1, 8, 16"):
        runtime.default_lattice_lanes(device)
    monkeypatch.delenv("CLSWAY_LATTICE_LANES")
    gpu = device.type & cl.device_type.GPU
    assert runtime.default_lattice_lanes(device) == (1 if gpu else 8)
    one, eight = runtime.get_runtime(device, lattice_lanes=1), runtime.get_runtime(device, lattice_lanes=8)
    assert (one.lattice_lanes, eight.lattice_lanes) == (1, 8) and one is not eight
    assert runtime.get_runtime(one) is one and runtime.get_backend(one, lattice_lanes=8) is eight
    with pytest.raises(ValueError, match="must be one of 1, 8, 16"):
        runtime.get_runtime(device, lattice_lanes=4)


def test_a_gpu_is_asked_for_correctly_rounded_divide_and_sqrt():
    class Device:
        def __init__(self, kind, config):
            self.type, self.single_fp_config = kind, config
    rounded = cl.device_fp_config.CORRECTLY_ROUNDED_DIVIDE_SQRT
    assert runtime.ROUNDED_OPTION in runtime.build_options(Device(cl.device_type.GPU, rounded))
    assert runtime.ROUNDED_OPTION not in runtime.build_options(Device(cl.device_type.GPU, 0))  # not offered: not asked
    assert runtime.build_options(Device(cl.device_type.CPU, rounded)) == list(runtime.BUILD_OPTIONS)


def test_clsway_leaves_the_environment_as_it_finds_it_and_pocl_still_caches(tmp_path):
    """Importing clsway and opening a device sets no POCL_CACHE_DIR (a library's user, and the
    processes it starts, keep the environment they set), and PoCL still caches the programs
    built, in its own default folder."""
    import os
    import subprocess
    import sys
    script = ("import os, clsway, clsway.runtime as r\n"
              "assert 'POCL_CACHE_DIR' not in os.environ, 'set on import'\n"
              "r.get_runtime().kernel('forest', 'forest_place')\n"
              "assert 'POCL_CACHE_DIR' not in os.environ, 'set by the runtime'\n")
    env = {k: v for k, v in os.environ.items() if k != "POCL_CACHE_DIR"} | {"XDG_CACHE_HOME": str(tmp_path)}
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    assert any((tmp_path / "pocl" / "kcache").rglob("program.bc")), "PoCL cached nothing"


def test_launch_plans_are_bounded_and_safe_to_share_between_threads():
    """The plans every backend shares keep the most recently used, at most ``limit`` of them,
    and threads launching at once (the editor's preview beside a render) never see a plan go
    between finding it and marking it used."""
    import collections
    import threading
    import time

    from clsway.backend import _PlanCache
    plans, made = _PlanCache(limit=3), []

    def plan(key):
        made.append(key)
        return ("plan", key)

    for key in (1, 2, 3, 1, 4, 1, 2):  # 4 pushes out 2 (1 was used since); 2 then pushes out 3
        assert plans.get(key, lambda key=key: plan(key)) == ("plan", key)
    assert made == [1, 2, 3, 4, 2] and len(plans) == 3

    class Slow(collections.OrderedDict):
        """Lingers after each lookup, letting another thread run there: CPython seldom switches
        threads between these C calls on its own, which would hide the race."""
        def get(self, key, default=None):
            found = super().get(key, default)
            time.sleep(1e-4)
            return found

    plans._plans = Slow(plans._plans)
    failures = []

    def hammer(seed):
        try:
            for i in range(200):
                key = (seed * 7 + i) % 11
                assert plans.get(key, lambda key=key: ("plan", key)) == ("plan", key)
        except Exception as exc:  # noqa: BLE001 -- any failure in a thread is the test's
            failures.append(exc)

    threads = [threading.Thread(target=hammer, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures[:3]
    assert len(plans) == 3
