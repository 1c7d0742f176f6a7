"""OpenCL device choice, program build and kernel cache.

This is the only module that knows pyopencl's context/queue details. Everything else asks
for a :class:`Runtime` with :func:`get_runtime` and calls kernels through ``clsway.ops``.

Device choice, first match wins:
  1. the ``device=`` argument (a ``'platform[:device]'`` string or a ``pyopencl.Device``);
  2. the ``CLSWAY_DEVICE`` environment variable (``'platform[:device]'``);
  3. a GPU, if any platform has one;
  4. PoCL's CPU device;
  5. any other device.
``platform`` and ``device`` are either an index (``'0:1'``) or a case-insensitive substring of
the name (``'nvidia'``, ``'portable:pthread'``).
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

# PoCL reads its kernel cache location once, when it is first loaded: set it before any
# platform query so that rebuilt programs come from the cache (0.03 s instead of ~1 s).
os.environ.setdefault(
    "POCL_CACHE_DIR", str(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "clsway" / "pocl")
)

import numpy as np  # noqa: E402
import pyopencl as cl  # noqa: E402

BUILD_OPTIONS = ("-cl-std=CL1.2",)


class DeviceError(RuntimeError):
    """No usable OpenCL device, or the one asked for does not exist."""


def kernel_dir() -> Path:
    """The folder holding the ``.cl`` sources: ``CLSWAY_KERNEL_DIR`` when set (kernel
    development, and the test that checks Oclgrind catches a bad access), else inside the
    package when installed from a wheel, else beside it in a source checkout."""
    override = os.environ.get("CLSWAY_KERNEL_DIR")
    if override:
        if not (Path(override) / "common.h").is_file():
            raise DeviceError(f"CLSWAY_KERNEL_DIR={override}: no common.h there")
        return Path(override)
    here = Path(__file__).resolve().parent
    for candidate in (here / "kernels", here.parent / "kernels"):
        if (candidate / "common.h").is_file():
            return candidate
    raise DeviceError(f"kernel sources not found next to {here} (looked for kernels/common.h)")


@dataclass(frozen=True)
class DeviceInfo:
    platform_index: int
    device_index: int
    platform: str
    name: str
    kind: str
    compute_units: int
    global_mem_mb: int

    @property
    def spec(self) -> str:
        return f"{self.platform_index}:{self.device_index}"


def _platforms() -> list:
    try:
        return cl.get_platforms()
    except cl.Error as exc:  # PLATFORM_NOT_FOUND_KHR when no ICD is installed at all
        raise DeviceError(
            "no OpenCL platform found (" + str(exc).strip() + "). Install one: "
            "`pip install pocl-binary-distribution` for the CPU, or a GPU driver's OpenCL ICD "
            "(its .icd file in /etc/OpenCL/vendors, or point OCL_ICD_VENDORS at it)."
        ) from exc


def list_devices() -> list[DeviceInfo]:
    """Every device of every platform, in platform order."""
    infos = []
    for pi, platform in enumerate(_platforms()):
        try:
            devices = platform.get_devices()
        except cl.Error:
            continue
        for di, device in enumerate(devices):
            infos.append(
                DeviceInfo(
                    pi,
                    di,
                    platform.name.strip(),
                    device.name.strip(),
                    cl.device_type.to_string(device.type),
                    device.max_compute_units,
                    device.global_mem_size // 2**20,
                )
            )
    if not infos:
        raise DeviceError("OpenCL platforms exist but none has a device: " + ", ".join(p.name for p in _platforms()))
    return infos


def _match(items, key: str, describe) -> int:
    if key.strip().isdigit():
        index = int(key)
        if index < len(items):
            return index
        raise DeviceError(f"index {index} out of range; there are {len(items)}: " + "; ".join(map(describe, items)))
    hits = [i for i, item in enumerate(items) if key.lower() in describe(item).lower()]
    if not hits:
        raise DeviceError(f"nothing matches {key!r}; available: " + "; ".join(map(describe, items)))
    return hits[0]


def select_device(device=None) -> cl.Device:
    """Resolve the device rules of this module's docstring to one ``pyopencl.Device``."""
    if isinstance(device, cl.Device):
        return device
    spec = device if device is not None else os.environ.get("CLSWAY_DEVICE") or None
    platforms = _platforms()
    if spec is not None:
        source = "device=" if device is not None else "CLSWAY_DEVICE="
        platform_key, _, device_key = str(spec).partition(":")
        try:
            platform = platforms[_match(platforms, platform_key, lambda p: p.name)]
            devices = platform.get_devices()
            return devices[_match(devices, device_key or "0", lambda d: d.name)]
        except DeviceError as exc:
            raise DeviceError(f"{source}{spec!r}: {exc}") from None
    candidates = [(p, d) for p in platforms for d in _safe_devices(p)]
    if not candidates:
        raise DeviceError("OpenCL platforms exist but none has a device")
    for _, d in candidates:
        if d.type & cl.device_type.GPU:
            return d
    for p, d in candidates:
        if "portable computing language" in p.name.lower() or "pocl" in p.name.lower():
            return d
    return candidates[0][1]


def _safe_devices(platform) -> list:
    try:
        return platform.get_devices()
    except cl.Error:
        return []


class Runtime:
    """One context and in-order queue on one device, with its programs and kernels cached.

    Build each program once per context: ``kernel('forest', 'forest_place')`` compiles
    ``kernels/forest.cl`` with ``-cl-std=CL1.2 -I kernels/`` the first time, and hands out the
    same kernel object afterwards (pyopencl makes a new one on every attribute lookup).
    """

    def __init__(self, device: cl.Device):
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context)
        self._programs: dict[tuple, cl.Program] = {}
        self._kernels: dict[tuple, cl.Kernel] = {}
        self._lock = threading.Lock()

    def memory_limits(self) -> tuple[int, int]:
        """(global memory, largest single buffer) of the device, in bytes."""
        return int(self.device.global_mem_size), int(self.device.max_mem_alloc_size)

    @property
    def description(self) -> str:
        return f"{self.device.platform.name.strip()} / {self.device.name.strip()}"

    def program(self, stage: str, defines: tuple = ()) -> cl.Program:
        key = (stage, defines)
        with self._lock:
            if key not in self._programs:
                folder = kernel_dir()
                path = folder / f"{stage}.cl"
                source = path.read_text()
                options = [*BUILD_OPTIONS, "-I", str(folder), *(f"-D{d}" for d in defines)]
                try:
                    self._programs[key] = cl.Program(self.context, source).build(options=options)
                except cl.RuntimeError as exc:
                    raise DeviceError(f"building {path} for {self.description} failed:\n{exc}") from exc
            return self._programs[key]

    def kernel(self, stage: str, name: str, defines: tuple = ()) -> cl.Kernel:
        key = (stage, name, defines)
        if key not in self._kernels:
            program = self.program(stage, defines)
            with self._lock:
                self._kernels[key] = cl.Kernel(program, name)
        return self._kernels[key]

    # Buffers -----------------------------------------------------------------------------
    def to_device(self, array: np.ndarray) -> cl.Buffer:
        array = np.ascontiguousarray(array)
        flags = cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR
        return cl.Buffer(self.context, flags, size=max(array.nbytes, 4), hostbuf=array if array.nbytes else np.zeros(1, np.int32))

    def empty(self, nbytes: int) -> cl.Buffer:
        return cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=max(int(nbytes), 4))

    def zeros(self, nbytes: int) -> cl.Buffer:
        """A zero-filled buffer, filled on the device (no host array, no transfer)."""
        buffer = self.empty(nbytes)
        self.fill_zero(buffer, nbytes)
        return buffer

    def fill_zero(self, buffer: cl.Buffer, nbytes: int) -> None:
        """Zero the first ``nbytes`` (a multiple of 4) of a buffer, on the device."""
        cl.enqueue_fill_buffer(self.queue, buffer, np.zeros(1, np.float32), 0, max(int(nbytes), 4))

    def copy(self, buffer: cl.Buffer, nbytes: int) -> cl.Buffer:
        """A new device buffer holding the first ``nbytes`` of ``buffer`` (copied on the device)."""
        out = self.empty(nbytes)
        if nbytes:
            cl.enqueue_copy(self.queue, out, buffer, byte_count=int(nbytes))
        return out

    def to_device_into(self, array: np.ndarray, buffer: cl.Buffer) -> None:
        """Overwrite the start of an existing device buffer with ``array`` (blocking)."""
        array = np.ascontiguousarray(array)
        if array.nbytes:
            cl.enqueue_copy(self.queue, buffer, array, is_blocking=True)

    def to_host(self, buffer: cl.Buffer, shape, dtype) -> np.ndarray:
        out = np.empty(shape, dtype)
        self.to_host_into(buffer, out)
        return out

    def to_host_into(self, buffer: cl.Buffer, out: np.ndarray, wait: bool = True) -> None:
        """Copy into an existing contiguous host array; ``wait=False`` returns at once (the copy
        is done when the queue is finished)."""
        if out.nbytes:
            cl.enqueue_copy(self.queue, out, buffer, is_blocking=wait)

    def launch(self, kernel: cl.Kernel, count: int, *args, local_size: int = 64) -> None:
        """One work-item per element, global size rounded up (no non-uniform groups on PoCL):
        every kernel guards ``if (i >= count) return;``."""
        if count <= 0:
            return
        global_size = ((count + local_size - 1) // local_size) * local_size
        kernel(self.queue, (global_size,), (local_size,), np.int32(count), *args)


_runtimes: dict[int, Runtime] = {}
_runtimes_lock = threading.Lock()


def get_runtime(device=None) -> Runtime:
    """The one Runtime (context, queue, program cache) for the chosen device."""
    if isinstance(device, Runtime):
        return device
    chosen = select_device(device)
    key = chosen.int_ptr
    with _runtimes_lock:
        if key not in _runtimes:
            _runtimes[key] = Runtime(chosen)
        return _runtimes[key]


def all_runtimes() -> list[Runtime]:
    """A Runtime for every device present (tests run on each)."""
    return [get_runtime(d) for p in _platforms() for d in _safe_devices(p)]
