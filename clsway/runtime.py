"""OpenCL: device choice, program build and kernel cache, and the OpenCL backend.

This is the only module that imports pyopencl. Everything else asks for a :class:`Runtime` (an
:class:`clsway.backend.Backend`) with :func:`get_runtime` and launches kernels through the stage
modules (:mod:`clsway.stages`), which bind arguments by name.

Device choice, first match wins:
  1. the ``device=`` argument (a ``'platform[:device]'`` string or a ``pyopencl.Device``);
  2. the ``CLSWAY_DEVICE`` environment variable (``'platform[:device]'``);
  3. a GPU, if any platform has one;
  4. PoCL's CPU device;
  5. any other device.
Rules 3-5 pass over a device that cannot build a one-line kernel (:func:`build_failure`): PyPI's
PoCL 3.0 (LLVM 14) names a CPU it does not know "generic", which its compiler then refuses
("unknown target CPU 'generic'", seen on AMD Zen 5), where Debian's PoCL 3.1 picks a kernel
library by the CPU's features.
``platform`` and ``device`` are either an index (``'0:1'``) or a case-insensitive substring of
the name (``'nvidia'``, ``'portable:pthread'``).

Compiled programs are cached by PoCL itself, where ``POCL_CACHE_DIR`` says (the Makefile and the
tests point it into the checkout) or else in ``~/.cache/pocl/kcache`` (a rebuild 0.03 s instead
of ~1 s). clsway leaves that variable, like the rest of the environment, as it finds it: a
program that imports clsway, and the processes it starts, see the environment their user set.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from .backend import Backend, NumpyBackend, check_lattice_lanes
from .constants import LATTICE_LANE_CHOICES, LATTICE_LANES, kernel_defines
from .errors import DeviceError
from .kernel_source import kernel_dir, program_source

BUILD_OPTIONS = ("-cl-std=CL1.2",)
# A GPU's single-precision divide and sqrt are not correctly rounded unless asked (OpenCL 1.2 allows
# 2.5 and 3 ulp); the kernels rely on IEEE results for the same bits as PoCL and the NumPy reference.
ROUNDED_OPTION = "-cl-fp32-correctly-rounded-divide-sqrt"


def program_options(device, lattice_lanes: int) -> list[str]:
    """Everything a clsway program is built with on ``device``: build_options, the kernels' folder
    and the shared constants as -D defines (LATTICE_LANES the backend's choice)."""
    return [*build_options(device), "-I", str(kernel_dir()),
            *(f"-D{d}" for d in kernel_defines(LATTICE_LANES=lattice_lanes))]


def build_options(device) -> list[str]:
    """clsway's build options for ``device``: -cl-std=CL1.2, and on a non-CPU device that offers
    them, correctly rounded divide and sqrt (PoCL's CPU device rounds them correctly anyway)."""
    options = list(BUILD_OPTIONS)
    rounded = cl.device_fp_config.CORRECTLY_ROUNDED_DIVIDE_SQRT
    if not device.type & cl.device_type.CPU and device.single_fp_config & rounded:
        options.append(ROUNDED_OPTION)
    return options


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


LANES_VARIABLE = "CLSWAY_LATTICE_LANES"


def default_lattice_lanes(device: cl.Device) -> int:
    """The lattice lanes a Runtime on ``device`` takes unless told (Backend.lattice_lanes):
    ``CLSWAY_LATTICE_LANES`` (1, 8 or 16) where set; else 1 on a GPU (8-wide vectors there would
    cut the work-items 8x, spill registers and stride memory), else 8 (PoCL's CPU device, whose
    work-items are loops: the lanes are what its vector units see). 16 is for a CPU with 512-bit
    vectors, but not its default: on the AVX-512 Zen 5 here (PoCL 3.1) lattice_integrate took
    1.15-1.22x as long at 16 lanes, its blocks wrapping to the next column twice as often (docs/method.md).
    All give the same voxel particles to the bit (tests/test_lanes.py)."""
    given = _environment_lanes()
    return given if given is not None else 1 if device.type & cl.device_type.GPU else LATTICE_LANES


def _environment_lanes() -> int | None:
    given = os.environ.get(LANES_VARIABLE, "").strip()
    if not given:
        return None
    if given not in tuple(map(str, LATTICE_LANE_CHOICES)):
        raise DeviceError(f"{LANES_VARIABLE}={given!r}: must be one of {', '.join(map(str, LATTICE_LANE_CHOICES))}")
    return int(given)


PROBE_SOURCE = "__kernel void probe(__global float *out) { out[get_global_id(0)] = sqrt(2.0f); }"
_build_failures: dict[int, str | None] = {}


def build_failure(device: cl.Device) -> str | None:
    """None when ``device`` builds a one-line kernel with clsway's options, else the compiler's
    complaint (once per device and process; PoCL's cache makes the probe about 0.05 s)."""
    key = device.int_ptr
    if key not in _build_failures:
        try:
            cl.Program(cl.Context([device]), PROBE_SOURCE).build(options=list(BUILD_OPTIONS))
            _build_failures[key] = None
        except cl.Error as exc:
            lines = [line.strip() for line in str(exc).splitlines() if "error" in line.lower() and line.strip()]
            _build_failures[key] = (lines[-1] if lines else str(exc).strip().splitlines()[0])[:300]
    return _build_failures[key]


def _usable(platforms) -> list:
    """The (platform, device) pairs that build kernels; DeviceError naming each device's complaint
    where devices exist but none builds."""
    present = [(p, d) for p in platforms for d in _safe_devices(p)]
    usable = [(p, d) for p, d in present if build_failure(d) is None]
    if present and not usable:
        raise _unusable([(p, d, build_failure(d)) for p, d in present])
    return usable


def _unusable(failures) -> DeviceError:
    listed = "; ".join(f"{p.name.strip()} / {d.name.strip()}: {why}" for p, d, why in failures)
    return DeviceError(
        f"no OpenCL device here can build clsway's kernels ({listed}). PyPI's PoCL 3.0 does not know "
        "CPUs newer than its LLVM 14 (e.g. AMD Zen 5: \"unknown target CPU 'generic'\"): install Debian's "
        "`apt-get install pocl-opencl-icd` (`make setup` does, as root), or a GPU driver's OpenCL ICD.")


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
    candidates = _usable(platforms)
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


def _padded(nbytes: int) -> int:
    """Buffer sizes in whole 4-byte words (fills write words), never empty."""
    return max((nbytes + 3) // 4 * 4, 4)


class Runtime(Backend):
    """One context and in-order queue on one device, with its programs and kernels cached: the
    OpenCL backend.

    ``kernel('forest', 'forest_place')`` compiles ``kernels/forest.cl`` with ``-cl-std=CL1.2
    -I kernels/`` and the shared constants as ``-D`` defines the first time, and hands out the
    same kernel object afterwards (pyopencl makes a new one on every attribute lookup).
    """

    name = "opencl"

    def __init__(self, device: cl.Device, lattice_lanes: int | None = None):
        super().__init__(default_lattice_lanes(device) if lattice_lanes is None else lattice_lanes)
        self.device = device
        self.context = cl.Context([device])
        self.queue = cl.CommandQueue(self.context)
        self._programs: dict[str, cl.Program] = {}
        self._kernels: dict[tuple, cl.Kernel] = {}
        self._lock = threading.Lock()

    def memory_limits(self) -> tuple[int, int]:
        """(global memory, largest single buffer) of the device, in bytes."""
        return int(self.device.global_mem_size), int(self.device.max_mem_alloc_size)

    @property
    def description(self) -> str:
        return f"{self.device.platform.name.strip()} / {self.device.name.strip()}"

    def program(self, stage: str) -> cl.Program:
        with self._lock:
            if stage not in self._programs:
                path = kernel_dir() / f"{stage}.cl"
                source = program_source(stage)
                options = program_options(self.device, self.lattice_lanes)
                try:
                    self._programs[stage] = cl.Program(self.context, source).build(options=options)
                except cl.RuntimeError as exc:
                    raise DeviceError(f"building {path} for {self.description} failed:\n{exc}") from exc
            return self._programs[stage]

    def kernel(self, stage: str, name: str) -> cl.Kernel:
        key = (stage, name)
        if key not in self._kernels:
            program = self.program(stage)
            with self._lock:
                self._kernels[key] = cl.Kernel(program, name)
        return self._kernels[key]

    # Backend: buffers ---------------------------------------------------------------------
    def zeros(self, shape, dtype) -> cl.Buffer:
        """A zero-filled buffer, filled on the device (no host array, no transfer)."""
        size = _padded(int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
        buffer = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=size)
        cl.enqueue_fill_buffer(self.queue, buffer, np.zeros(1, np.uint32), 0, size)
        return buffer

    def upload(self, array: np.ndarray) -> cl.Buffer:
        array = np.ascontiguousarray(array)
        buffer = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=_padded(array.nbytes))
        if array.nbytes:
            cl.enqueue_copy(self.queue, buffer, array, is_blocking=True)
        return buffer

    def copy(self, buffer: cl.Buffer, shape, dtype) -> cl.Buffer:
        """A new device buffer holding the first (shape, dtype) bytes of ``buffer``, copied on the device."""
        nbytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        out = cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=_padded(nbytes))
        if nbytes:
            cl.enqueue_copy(self.queue, out, buffer, byte_count=nbytes)
        return out

    def download(self, buffer: cl.Buffer, shape, dtype) -> np.ndarray:
        out = np.empty(shape, dtype)
        if out.nbytes:
            cl.enqueue_copy(self.queue, out, buffer, is_blocking=True)
        return out

    def download_into(self, buffer: cl.Buffer, out: np.ndarray) -> None:
        if out.nbytes:
            cl.enqueue_copy(self.queue, out, buffer, is_blocking=False)

    def download_range(self, buffer: cl.Buffer, byte_offset: int, out: np.ndarray) -> None:
        if out.nbytes:
            cl.enqueue_copy(self.queue, out, buffer, src_offset=int(byte_offset), is_blocking=True)

    def write(self, buffer: cl.Buffer, array: np.ndarray) -> None:
        array = np.ascontiguousarray(array)
        if array.nbytes:
            cl.enqueue_copy(self.queue, buffer, array, is_blocking=True)

    def fill_zero(self, buffer: cl.Buffer) -> None:
        cl.enqueue_fill_buffer(self.queue, buffer, np.zeros(1, np.uint32), 0, buffer.size)

    def finish(self) -> None:
        self.queue.finish()

    # Backend: kernels ---------------------------------------------------------------------
    def run(self, sig, count: int, values: dict, local_size: int, items: int | None = None) -> None:
        """One work-item per element (or ``items`` work-items), global size rounded up (no
        non-uniform groups on PoCL): every kernel guards its work-items (``if (i >= count)
        return;``, or against its own item count when it steps several elements each)."""
        self.enqueue(self.kernel(sig.stage, sig.name), count, *(values[p.name] for p in sig.params),
                     local_size=local_size, items=items)

    def enqueue(self, kernel: cl.Kernel, count: int, *args, local_size: int = 64, items: int | None = None) -> None:
        items = count if items is None else items
        global_size = ((items + local_size - 1) // local_size) * local_size
        kernel(self.queue, (global_size,), (local_size,), np.int32(count), *args)


_runtimes: dict[tuple[int, int], Runtime] = {}
_runtimes_lock = threading.Lock()


def get_runtime(device=None, lattice_lanes: int | None = None) -> Runtime:
    """The one Runtime (context, queue, program cache) for the chosen device and lattice lanes
    (default: :func:`default_lattice_lanes`)."""
    if isinstance(device, Runtime) and lattice_lanes in (None, device.lattice_lanes):
        return device
    chosen = select_device(device.device if isinstance(device, Runtime) else device)
    lanes = default_lattice_lanes(chosen) if lattice_lanes is None else check_lattice_lanes(lattice_lanes)
    key = (chosen.int_ptr, lanes)
    with _runtimes_lock:
        if key not in _runtimes:
            _runtimes[key] = Runtime(chosen, lanes)
        return _runtimes[key]


def get_backend(device=None, lattice_lanes: int | None = None) -> Backend:
    """A backend for ``device``: a Backend is used as it is, ``"numpy"`` gives the NumPy
    reference, anything else an OpenCL device (:func:`get_runtime`); ``lattice_lanes`` as the
    device's default unless given (the NumPy reference: as ``CLSWAY_LATTICE_LANES``, else 8)."""
    if isinstance(device, Backend) and lattice_lanes in (None, device.lattice_lanes):
        return device
    if isinstance(device, NumpyBackend) or (isinstance(device, str) and device.strip().lower() == "numpy"):
        if lattice_lanes is None:
            lattice_lanes = _environment_lanes() or LATTICE_LANES
        return NumpyBackend(lattice_lanes)
    return get_runtime(device, lattice_lanes)


def describe_devices() -> list[str]:
    """One line per device, ``*`` marking the one clsway would pick (``clsway devices``)."""
    infos, chosen = list_devices(), select_device()
    devices = [_safe_devices(p) for p in _platforms()]
    lines = []
    for d in infos:
        mark = "*" if d.name == chosen.name.strip() and d.platform == chosen.platform.name.strip() else " "
        why = build_failure(devices[d.platform_index][d.device_index])
        lines.append(f"{mark} {d.spec:5s} {d.platform} | {d.name} | {d.kind} | {d.compute_units} CU | {d.global_mem_mb} MiB"
                     + (f" | cannot build kernels: {why}" if why else ""))
    lines.append("(* = default; choose with --device or CLSWAY_DEVICE='platform[:device]'; --device numpy: the NumPy reference)")
    return lines


def all_runtimes() -> list[Runtime]:
    """A Runtime for every device present that builds kernels (tests run on each)."""
    return [get_runtime(d) for _, d in _usable(_platforms())]
