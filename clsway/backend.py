"""Backends run the kernels: OpenCL (:class:`clsway.runtime.Runtime`) or the NumPy reference
(:class:`NumpyBackend`), behind one interface, so that a stage, or a whole step, runs on either
and the two can be compared. This module knows no device: :func:`clsway.runtime.get_backend`
picks one (the layers read one way: kernel_source, backend, runtime).

A launch binds arguments to the kernel's parameters **by name**, as read from its ``.cl`` signature
(:mod:`clsway.kernel_source`): each parameter is looked up in the keyword arguments, then in the
sources given (Params, Model, State, in that order). A name ``X_next`` binds the back buffer of
the double-buffered field ``X`` and the launch then swaps X's buffers; ``X_prev`` binds the back
buffer without swapping. A string keyword argument names a field to bind instead (how one kernel
serves two noise banks). Scalars are converted to the types the signature declares.
"""
from __future__ import annotations

import collections
import functools
import importlib
import inspect
import os
import threading

import numpy as np

from .constants import LATTICE_LANE_CHOICES, LATTICE_LANES
from .kernel_source import signature


class BindError(TypeError):
    """A launch could not bind a kernel parameter (a bug in the caller: no field of that name or dtype)."""


def check_lattice_lanes(lanes, where: str = "lattice lanes") -> int:
    if lanes not in LATTICE_LANE_CHOICES:
        raise ValueError(f"{where}: must be one of {', '.join(map(str, LATTICE_LANE_CHOICES))}, got {lanes!r}")
    return int(lanes)


class Backend:
    """``lattice_lanes``: the voxel particles one work-item of the lattice and the wind gather
    steps (the -D LATTICE_LANES of its programs, and so the lattice blocks every build on it cuts),
    fixed when the backend is made: a simulation reads it from its backend, so no thread can change
    it under another."""
    name = "backend"

    def __init__(self, lattice_lanes: int = LATTICE_LANES):
        self.bytes_moved = 0  # floor of the bytes every launch so far read or wrote (see launch)
        self.lattice_lanes = check_lattice_lanes(lattice_lanes)

    # buffers: implemented by each backend ------------------------------------------------------
    def zeros(self, shape, dtype):
        raise NotImplementedError

    def upload(self, array: np.ndarray):
        raise NotImplementedError

    def copy(self, buffer, shape, dtype):
        raise NotImplementedError

    def download(self, buffer, shape, dtype) -> np.ndarray:
        raise NotImplementedError

    def download_into(self, buffer, out: np.ndarray) -> None:
        """Copy a buffer into a host array; done by the next :meth:`finish` (may return at once)."""
        out[...] = self.download(buffer, out.shape, out.dtype)

    def download_range(self, buffer, byte_offset: int, out: np.ndarray) -> None:
        """Copy ``out.nbytes`` bytes of a buffer, from ``byte_offset``, into ``out`` (blocking)."""
        raise NotImplementedError

    def write(self, buffer, array: np.ndarray) -> None:
        raise NotImplementedError

    def fill_zero(self, buffer) -> None:
        raise NotImplementedError

    def finish(self) -> None:
        """Wait until everything launched so far is done."""

    def run(self, sig, count: int, values: dict, local_size: int, items: int | None = None) -> None:
        raise NotImplementedError

    # launching --------------------------------------------------------------------------------
    def launch(self, stage: str, kernel: str, count: int, *sources, local_size: int = 64, items: int | None = None,
               whole: bool = False, **args) -> None:
        """Run ``kernel`` of ``kernels/<stage>.cl`` over ``count`` elements: one work-item each, or
        ``items`` work-items (each then steps several elements; the kernel's ``count`` is still
        the elements', which the byte floor counts). The byte floor counts a bound array for no
        more rows than ``count``, or, with ``whole``, all of it (elements that own rows of other
        arrays: a leaf steps all its vertices)."""
        key = (stage, kernel, os.environ.get("CLSWAY_KERNEL_DIR"), *map(type, sources),
               *((k, v) if v.__class__ is str else k for k, v in args.items()))
        sig, steps = _plans.get(key, lambda: (signature(stage, kernel), _plan(signature(stage, kernel), sources, args)))
        values, moved, swaps = {}, 0, False
        for name, where, field, back, swap, scalar_type in steps:
            if where < 0:
                value = args[name]
            elif field is None:
                value = getattr(sources[where], args.get(name, name))
            else:
                owner = sources[where]
                value = owner.buffer(field, back)
                nbytes, row = owner.sizes(field)
                moved += nbytes if whole or nbytes < count * row else count * row
                swaps |= swap
            values[name] = value if scalar_type is None else scalar_type(value)
        if count > 0:
            self.run(sig, int(count), values, local_size, items)
        self.bytes_moved += moved
        if swaps:
            for name, where, field, back, swap, scalar_type in steps:
                if swap:
                    sources[where].swap(field)


class _PlanCache:
    """The launch plans of the kernels launched lately, shared by every backend and thread: the
    least recently used goes past ``limit`` (a key holds the kernel folder of its time and the
    source types, so a process that keeps changing either would otherwise keep every plan)."""

    def __init__(self, limit: int):
        self.limit = limit
        self._plans: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()

    def get(self, key, make):
        with self._lock:
            plan = self._plans.get(key)
            if plan is not None:
                self._plans.move_to_end(key)
                return plan
        plan = make()  # outside the lock: reading a .cl file need not stall other threads' launches
        with self._lock:
            self._plans[key] = plan
            while len(self._plans) > self.limit:
                self._plans.popitem(last=False)
        return plan

    def __len__(self) -> int:
        return len(self._plans)


_plans = _PlanCache(limit=512)  # a simulation launches about 40 kernels with their own plans


def _plan(sig, sources, args) -> list[tuple]:
    """How each parameter of ``sig`` binds, checked once per (kernel, kinds of sources, arguments):
    (name, source index or -1 for an argument, field name or None, back buffer, swaps, scalar type
    or None for a buffer)."""
    plan = []
    for p in sig.params:
        given = args.get(p.name)
        if p.name in args and not isinstance(given, str):
            if not p.pointer and not np.isscalar(given):
                raise BindError(f"{sig.name}: parameter {p.name} is a scalar ({p.ctype}), got {type(given).__name__}")
            plan.append((p.name, -1, None, False, False, None if p.pointer else p.dtype.type))
            continue
        target = given if isinstance(given, str) else p.name
        for index, source in enumerate(sources):
            resolve = getattr(source, "resolve", None)
            if resolve is not None:  # Model or State
                hit = resolve(target)
                if hit is None:
                    continue
                _, field, swap = hit
                if not p.pointer:
                    raise BindError(f"{sig.name}: parameter {p.name} is a scalar ({p.ctype}), bound to the field {field}")
                if np.dtype(source.FIELDS[field].dtype) != p.dtype:
                    raise BindError(f"{sig.name}: parameter {p.name} is {p.ctype}*, the field bound to it ({field}) "
                                    f"is {np.dtype(source.FIELDS[field].dtype)}")
                plan.append((p.name, index, field, target != field, swap, None))
                break
            if hasattr(source, target):  # Params
                if p.pointer:
                    raise BindError(f"{sig.name}: parameter {p.name} is a buffer, bound to the scalar {target}")
                plan.append((p.name, index, None, False, False, p.dtype.type))
                break
        else:
            raise BindError(f"{sig.name}: no argument, param or field named {target!r}"
                            + (f" (for parameter {p.name!r})" if target != p.name else ""))
    return plan


@functools.cache
def _takes_lattice_lanes(twin) -> bool:
    return "lattice_lanes" in inspect.signature(twin).parameters


class NumpyBackend(Backend):
    """The reference backend: buffers are NumPy arrays in their declared shapes, and a launch calls
    ``clsway.reference.<stage>.<kernel>(count, **arguments)``, which writes its outputs in place."""

    name = "numpy"
    description = "NumPy reference"

    def zeros(self, shape, dtype):
        return np.zeros(shape, dtype)

    def upload(self, array):
        return np.array(array, copy=True)

    def copy(self, buffer, shape, dtype):
        return np.array(buffer, dtype=dtype, copy=True).reshape(shape)

    def download(self, buffer, shape, dtype):
        return np.array(buffer, dtype=dtype, copy=True).reshape(shape)

    def download_range(self, buffer, byte_offset, out):
        out.reshape(-1).view(np.uint8)[:] = buffer.reshape(-1).view(np.uint8)[byte_offset:byte_offset + out.nbytes]

    def write(self, buffer, array):
        buffer[...] = np.asarray(array).reshape(buffer.shape)

    def fill_zero(self, buffer):
        buffer[...] = 0

    def run(self, sig, count, values, local_size, items=None):
        twin = getattr(importlib.import_module(f"clsway.reference.{sig.stage}"), sig.name)
        # the build's choices a kernel gets as -D defines, a twin as keywords where it takes them
        if _takes_lattice_lanes(twin):
            values = {**values, "lattice_lanes": self.lattice_lanes}
        twin(count, **values)

    def memory_limits(self) -> tuple[int, int]:
        return 1 << 62, 1 << 62

