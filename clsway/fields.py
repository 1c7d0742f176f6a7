"""Declared arrays: every array of the simulation is declared once, with its shape, dtype, unit
and meaning (:class:`Field`), on a class of :class:`Arrays` (the Model and the State). Allocation,
checkpoints, the device memory estimate and the benchmark's byte counts all follow from these
declarations; nothing lists the buffers a second time.

Shapes are tuples of dimension names (``("particles", 3)``) resolved against a dims table when
a scene is built, so that the memory a scene needs is known before anything is allocated.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np


@dataclass(frozen=True)
class Field:
    shape: tuple            # dimension names (str) or sizes (int)
    dtype: type
    unit: str
    doc: str
    group: str              # what it belongs to in the memory estimate (lattice, noise, leaves, ...)
    double: bool = False    # two buffers, X and X_next; a launch that writes X_next swaps them
    keep_previous: bool = False  # the back buffer holds the previous step's X (read as X_prev)
    scratch: bool = False   # rewritten before it is read in every step: not checkpointed
    fill: float = 0.0       # every element's value where allocation is given none (multipliers: 1)

    def resolve(self, dims: dict) -> tuple[int, ...]:
        return tuple(_size(d, dims) for d in self.shape)

    def nbytes(self, dims: dict) -> int:
        return int(np.prod(self.resolve(dims), dtype=np.int64)) * np.dtype(self.dtype).itemsize

    def row_bytes(self, dims: dict) -> int:
        """Bytes of one element along the first axis."""
        return int(np.prod(self.resolve(dims)[1:], dtype=np.int64)) * np.dtype(self.dtype).itemsize


def _size(d, dims: dict) -> int:
    """A dimension: a size, a name in ``dims``, or ``"name+1"`` (CSR start arrays)."""
    if isinstance(d, str):
        return int(dims[d[:-2]]) + 1 if d.endswith("+1") else int(dims[d])
    return int(d)


@dataclass(frozen=True)
class Scalar:
    """A kernel's scalar argument that is not a Params field: given at each launch."""
    dtype: type
    unit: str
    doc: str


class Arrays:
    """A set of declared arrays on one backend: the declared fields become attributes holding
    that backend's buffers (device buffers, or NumPy arrays for the reference backend)."""

    FIELDS: ClassVar[dict[str, Field]] = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        fields = {}
        for name, value in list(vars(cls).items()):
            if isinstance(value, Field):
                fields[name] = value
                delattr(cls, name)  # instances hold buffers under these names
        cls.FIELDS = fields

    def __init__(self, backend, dims: dict):
        self.backend = backend
        self.dims = dict(dims)
        self._front: dict = {}
        self._back: dict = {}
        self._sizes: dict = {}

    def sizes(self, name: str) -> tuple[int, int]:
        """(bytes, bytes per row along the first axis) of a field (cached: launches count them)."""
        if name not in self._sizes:
            f = self.FIELDS[name]
            self._sizes[name] = (f.nbytes(self.dims), f.row_bytes(self.dims))
        return self._sizes[name]

    # declarations -------------------------------------------------------------------------
    @classmethod
    def memory(cls, dims: dict) -> dict[str, int]:
        """Bytes per group that allocating these fields takes (double buffers twice)."""
        out: dict[str, int] = {}
        for f in cls.FIELDS.values():
            out[f.group] = out.get(f.group, 0) + f.nbytes(dims) * (2 if f.double else 1)
        return out

    def shape(self, name: str) -> tuple[int, ...]:
        return self.FIELDS[name].resolve(self.dims)

    # allocation ---------------------------------------------------------------------------
    @classmethod
    def allocate(cls, backend, dims: dict, initial: dict | None = None):
        """Every field on ``backend``: from ``initial`` (a host array, or a buffer of the same
        backend to copy) where given, else the field's ``fill`` (zeros, or ones for a multiplier).
        Back buffers start as zeros."""
        out = cls(backend, dims)
        initial = initial or {}
        unknown = set(initial) - set(cls.FIELDS)
        if unknown:
            raise KeyError(f"{cls.__name__}: no declared field {sorted(unknown)[0]!r}")
        for name, f in cls.FIELDS.items():
            shape, dtype = f.resolve(dims), np.dtype(f.dtype)
            value = initial.get(name)
            if value is None and f.fill:
                out._front[name] = backend.upload(np.full(shape, f.fill, dtype))
            elif value is None:
                out._front[name] = backend.zeros(shape, dtype)
            elif isinstance(value, np.ndarray):
                out._front[name] = backend.upload(out._checked(name, value))
            else:
                out._front[name] = backend.copy(value, shape, dtype)
            if f.double:
                out._back[name] = backend.zeros(shape, dtype)
        return out

    def _checked(self, name: str, array) -> np.ndarray:
        shape, dtype = self.shape(name), np.dtype(self.FIELDS[name].dtype)
        array = np.asarray(array)
        if array.shape != shape:
            raise ValueError(f"{type(self).__name__}.{name}: shape {array.shape}, declared {shape}")
        return np.ascontiguousarray(array, dtype)

    def clone(self, backend):
        """The same arrays, copied onto another backend (front and back buffers)."""
        out = type(self)(backend, self.dims)
        for name, f in self.FIELDS.items():
            out._front[name] = backend.upload(self.host(name))
            if f.double:
                out._back[name] = backend.upload(self.host(name, back=True))
        return out

    # access -------------------------------------------------------------------------------
    def __getattr__(self, name: str):
        front = self.__dict__.get("_front")
        if front is not None and name in front:
            return front[name]
        raise AttributeError(f"{type(self).__name__} has no field {name!r}")

    def resolve(self, name: str):
        """(buffer, field name, swaps) for a kernel parameter name: ``X`` is the current buffer of X;
        ``X_next`` and ``X_prev`` the back buffer of a double-buffered X (``swaps``: the launch
        writing ``X_next`` makes it current). None when this set has no such field."""
        if name in self.FIELDS:
            return self._front[name], name, False
        for suffix in ("_next", "_prev"):
            base = name[: -len(suffix)]
            if name.endswith(suffix) and base in self.FIELDS and self.FIELDS[base].double:
                return self._back[base], base, suffix == "_next"
        return None

    def zero(self, name: str) -> None:
        """Fill a field with zeros, on the backend (no transfer)."""
        self.backend.fill_zero(self._front[name])

    def swap(self, name: str) -> None:
        self._front[name], self._back[name] = self._back[name], self._front[name]

    def buffer(self, name: str, back: bool = False):
        """The backend's buffer of a field (its back buffer, of a double-buffered field, with ``back``)."""
        return self._back[name] if back else self._front[name]

    def host(self, name: str, back: bool = False) -> np.ndarray:
        """A host copy of a field, in its declared shape."""
        f = self.FIELDS[name]
        return self.backend.download(self.buffer(name, back), f.resolve(self.dims), np.dtype(f.dtype))

    def write(self, name: str, array, back: bool = False) -> None:
        """Overwrite a field (its declared shape and dtype) with a host array."""
        self.backend.write(self.buffer(name, back), self._checked(name, array))

    # checkpoints --------------------------------------------------------------------------
    def checkpoint_keys(self) -> list[tuple[str, str, bool]]:
        """(key, field, back buffer) of every field that carries state from one step to the next
        (the back buffer too where it holds the previous step, as ``X_prev``)."""
        out = []
        for name, f in self.FIELDS.items():
            if not f.scratch:
                out.append((name, name, False))
                if f.keep_previous:
                    out.append((f"{name}_prev", name, True))
        return out

    def checkpoint(self) -> dict[str, np.ndarray]:
        """Host copies of every field of :meth:`checkpoint_keys`."""
        return {key: self.host(name, back) for key, name, back in self.checkpoint_keys()}

    def host_rows(self, name: str, first: int, count: int, back: bool = False) -> np.ndarray:
        """A host copy of ``count`` rows of a field from row ``first`` (a few numbers without the
        whole array: e.g. the last entry of a scan; or a checkpoint piece by piece)."""
        out = np.empty((count, *self.shape(name)[1:]), self.FIELDS[name].dtype)
        buffer = self._back[name] if back else self._front[name]
        self.backend.download_range(buffer, first * self.sizes(name)[1], out)
        return out

    def host_chunks(self, name: str, back: bool = False, chunk_bytes: int = 64 << 20):
        """A field's host copy in pieces of whole rows of at most ``chunk_bytes`` (one row at
        least), in order: for streaming a checkpoint without a whole copy in memory."""
        rows, row_bytes = self.shape(name)[0], self.sizes(name)[1]
        step = max(1, chunk_bytes // max(row_bytes, 1))
        for first in range(0, rows, step):
            yield self.host_rows(name, first, min(step, rows - first), back)

    def restore(self, arrays: dict) -> None:
        """Write a :meth:`checkpoint` back. Raises ValueError, before writing anything, when an
        array is missing or has another shape or dtype."""
        wanted = {}
        for name, f in self.FIELDS.items():
            if f.scratch:
                continue
            wanted[name] = (name, False)
            if f.keep_previous:
                wanted[f"{name}_prev"] = (name, True)
        for key, (name, _) in wanted.items():
            if key not in arrays:
                raise ValueError(f"checkpoint has no {key!r}")
            have_shape, have_dtype = _shape_and_dtype(arrays, key)
            shape = self.shape(name)
            if have_shape != shape or have_dtype != np.dtype(self.FIELDS[name].dtype):
                raise ValueError(f"checkpoint {key!r} is {have_dtype}{list(have_shape)}, this simulation needs "
                                 f"{np.dtype(self.FIELDS[name].dtype)}{list(shape)}")
        for key, (name, back) in wanted.items():
            self.write(name, arrays[key], back=back)
        self.backend.finish()


def _shape_and_dtype(arrays, key: str) -> tuple[tuple, np.dtype]:
    """An array's shape and dtype, from its .npy header where ``arrays`` is an open .npz (without
    reading the array: a checkpoint's arrays are read one at a time, when they are written)."""
    archive = getattr(arrays, "zip", None)
    if archive is not None:
        with archive.open(f"{key}.npy") as f:
            major, _ = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
            shape, _, dtype = read(f)
        return tuple(shape), np.dtype(dtype)
    a = np.asarray(arrays[key])
    return a.shape, a.dtype

