"""Backends run the kernels: OpenCL (:class:`clsway.runtime.OpenCLBackend`) or the NumPy
reference (:class:`NumpyBackend`), behind one interface, so that a stage, or a whole step, runs on
either and the two can be compared.

A launch binds arguments to the kernel's parameters **by name**, as read from its ``.cl`` signature
(:mod:`clsway.kernel_source`): each parameter is looked up in the keyword arguments, then in the
sources given (Params, Model, State, in that order). A name ``X_next`` binds the back buffer of
the double-buffered field ``X`` and the launch then swaps X's buffers; ``X_prev`` binds the back
buffer without swapping. A string keyword argument names a field to bind instead (how one kernel
serves two noise banks). Scalars are converted to the types the signature declares.
"""
from __future__ import annotations

import importlib

import numpy as np

from .kernel_source import signature


class BindError(TypeError):
    """A launch could not bind a kernel parameter (a bug in the caller: no field of that name or dtype)."""


class Backend:
    name = "backend"

    def __init__(self):
        self.bytes_moved = 0  # floor of the bytes every launch so far read or wrote (see launch)

    # buffers: implemented by each backend ------------------------------------------------------
    def zeros(self, shape, dtype):
        raise NotImplementedError

    def upload(self, array: np.ndarray):
        raise NotImplementedError

    def copy(self, buffer, shape, dtype):
        raise NotImplementedError

    def download(self, buffer, shape, dtype) -> np.ndarray:
        raise NotImplementedError

    def write(self, buffer, array: np.ndarray) -> None:
        raise NotImplementedError

    def fill_zero(self, buffer) -> None:
        raise NotImplementedError

    def finish(self) -> None:
        """Wait until everything launched so far is done."""

    def run(self, sig, count: int, values: dict, local_size: int) -> None:
        raise NotImplementedError

    # launching --------------------------------------------------------------------------------
    def launch(self, stage: str, kernel: str, count: int, *sources, local_size: int = 64, **args) -> None:
        """Run ``kernel`` of ``kernels/<stage>.cl`` over ``count`` work-items."""
        sig = signature(stage, kernel)
        values, swaps, moved = {}, [], 0
        for p in sig.params:
            value, owner, field, swap = self._bind(p.name, sources, args, kernel)
            if p.pointer:
                if field is not None:
                    if np.dtype(field.dtype) != p.dtype:
                        raise BindError(f"{kernel}: parameter {p.name} is {p.ctype}*, the field bound to it is "
                                        f"{np.dtype(field.dtype)}")
                    moved += min(field.nbytes(owner.dims), max(int(count), 0) * field.row_bytes(owner.dims))
                if swap:
                    swaps.append((owner, p.name[: -len("_next")]))
            else:
                if field is not None or not np.isscalar(value):
                    raise BindError(f"{kernel}: parameter {p.name} is a scalar ({p.ctype}), got {type(value).__name__}")
                value = p.dtype.type(value)
            values[p.name] = value
        if count > 0:
            self.run(sig, int(count), values, local_size)
        self.bytes_moved += moved
        for owner, name in swaps:
            owner.swap(name)

    @staticmethod
    def _bind(name: str, sources, args: dict, kernel: str):
        """(value, owner, field, swaps) of one parameter."""
        if name in args and not isinstance(args[name], str):
            return args[name], None, None, False
        target = args.get(name, name)
        for source in sources:
            resolve = getattr(source, "resolve", None)
            if resolve is not None:  # Model or State
                hit = resolve(target)
                if hit is not None:
                    buffer, field, swap = hit
                    return buffer, source, field, swap
            elif hasattr(source, target):  # Params
                return getattr(source, target), None, None, False
        raise BindError(f"{kernel}: no argument, param or field named {target!r}"
                        + (f" (for parameter {name!r})" if target != name else ""))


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

    def write(self, buffer, array):
        buffer[...] = np.asarray(array).reshape(buffer.shape)

    def fill_zero(self, buffer):
        buffer[...] = 0

    def run(self, sig, count, values, local_size):
        module = importlib.import_module(f"clsway.reference.{sig.stage}")
        getattr(module, sig.name)(count, **values)

    def memory_limits(self) -> tuple[int, int]:
        return 1 << 62, 1 << 62


def get_backend(device=None) -> Backend:
    """A backend for ``device``: a Backend is used as it is, ``"numpy"`` gives the NumPy
    reference, anything else an OpenCL device (:func:`clsway.runtime.get_runtime`)."""
    if isinstance(device, Backend):
        return device
    if isinstance(device, str) and device.strip().lower() == "numpy":
        return NumpyBackend()
    from .runtime import get_runtime
    return get_runtime(device)
