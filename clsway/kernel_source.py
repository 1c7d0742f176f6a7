"""The OpenCL sources: where they are, and every kernel's signature read from them.

The ``.cl`` file is the one declaration of a kernel's parameters: their names, order and types.
Both backends bind arguments to those names (:mod:`clsway.backend`), scalars are converted to the
types read here, and a test checks that every parameter has a declared field of that name and
dtype. No pyopencl here: tests and tools can read signatures without a device.

A process reads the kernel folder once, all of it (:func:`sources`), and both the signatures and
the programs built come from that one snapshot (``common.h`` pasted in, not read again by the
compiler): a kernel edited under a running job changes nothing in it. Each source's digest is in
every launch plan and in the caches a job writes (:func:`digests`), so that a cache continued by
other kernels is refused naming the file that changed.
"""
from __future__ import annotations

import functools
import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DeviceError

C_TYPES = {"float": np.float32, "float4": np.float32, "int": np.int32, "uint": np.uint32, "uchar": np.uint8, "ushort": np.uint16, "long": np.int64}


def kernel_dir() -> Path:
    """The folder holding the ``.cl`` sources: ``CLSWAY_KERNEL_DIR`` when set (kernel
    development, and the test that checks Oclgrind catches a bad access), else inside the
    package when installed from a wheel, else beside it in a source checkout."""
    return _kernel_dir(os.environ.get("CLSWAY_KERNEL_DIR"))


@functools.lru_cache(maxsize=8)
def _kernel_dir(override: str | None) -> Path:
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
class Param:
    name: str
    ctype: str
    pointer: bool   # a __global buffer
    const: bool     # a buffer the kernel only reads (an input), or a scalar

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(C_TYPES[self.ctype])


@dataclass(frozen=True)
class Signature:
    stage: str                 # the .cl file's stem
    name: str
    params: tuple[Param, ...]  # after the leading `const int count`

    @property
    def outputs(self) -> tuple[Param, ...]:
        return tuple(p for p in self.params if p.pointer and not p.const)


_KERNEL = re.compile(r"__kernel\s+void\s+(\w+)\s*\(([^)]*)\)", re.S)
_PARAM = re.compile(r"^(?P<q1>const\s+)?(?:__global\s+)?(?P<q2>const\s+)?(?P<type>\w+)\s*(?P<ptr>\*)?\s*(?P<name>\w+)$")


def _strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", "", re.sub(r"/\*.*?\*/", "", text, flags=re.S))


def parse_signatures(stage: str, text: str) -> dict[str, Signature]:
    """Every ``__kernel`` of one source text, by name. Raises ValueError on a parameter it cannot
    read, or a kernel whose first parameter is not ``const int count``."""
    out = {}
    for name, body in _KERNEL.findall(_strip_comments(text)):
        params = []
        for raw in (" ".join(p.split()) for p in body.split(",")):
            m = _PARAM.match(raw)
            if not m or m["type"] not in C_TYPES:
                raise ValueError(f"{stage}.cl: kernel {name}: cannot read parameter {raw!r}")
            pointer = bool(m["ptr"])
            const = bool(m["q2"] or m["q1"]) if pointer else True
            params.append(Param(m["name"], m["type"], pointer, const))
        if not params or params[0] != Param("count", "int", False, True):
            raise ValueError(f"{stage}.cl: kernel {name}: the first parameter must be `const int count`")
        out[name] = Signature(stage, name, tuple(params[1:]))
    return out


COMMON = "common.h"
_INCLUDE_COMMON = '#include "common.h"'


@functools.lru_cache(maxsize=8)
def _snapshot(folder: Path) -> dict[str, str]:
    """Every ``.cl`` and ``.h`` of the folder, read once: file name -> text."""
    return {p.name: p.read_text() for p in sorted(folder.iterdir()) if p.suffix in (".cl", ".h")}


def sources() -> dict[str, str]:
    """This process's snapshot of the kernel folder (file name -> text)."""
    return _snapshot(kernel_dir())


def program_source(stage: str) -> str:
    """The text of ``kernels/<stage>.cl`` to build, from the snapshot, with common.h pasted in
    where it is included (the compiler then reads no kernel file itself)."""
    snapshot = sources()
    name = f"{stage}.cl"
    if name not in snapshot:
        raise DeviceError(f"{kernel_dir() / name}: kernel source not found")
    text = snapshot[name]
    lines = text.split("\n")
    for k, line in enumerate(lines):
        if line.strip() == _INCLUDE_COMMON:  # #line keeps the compiler's messages in each file's own lines
            lines[k] = f'#line 1 "{COMMON}"\n{snapshot.get(COMMON, "")}\n#line {k + 2} "{name}"'
    return "\n".join(lines)


def digests() -> dict[str, str]:
    """File name -> the first 16 hex digits of the SHA-256 of its text, for every kernel source."""
    return {name: hashlib.sha256(text.encode()).hexdigest()[:16] for name, text in sources().items()}


def changed_sources(recorded: dict[str, str]) -> list[str]:
    """The kernel files whose digest differs from ``recorded`` (added and removed ones too)."""
    now = digests()
    return sorted(name for name in set(now) | set(recorded) if now.get(name) != recorded.get(name))


@functools.lru_cache(maxsize=None)
def _signatures(folder: Path, stage: str) -> dict[str, Signature]:
    text = _snapshot(folder).get(f"{stage}.cl")
    if text is None:
        raise DeviceError(f"{folder / stage}.cl: kernel source not found")
    return parse_signatures(stage, text)


@functools.lru_cache(maxsize=None)
def _signature(folder: Path, stage: str, kernel: str) -> Signature:
    table = _signatures(folder, stage)
    try:
        return table[kernel]
    except KeyError:
        raise DeviceError(f"{folder / stage}.cl: no kernel {kernel!r} (has: {', '.join(table)})") from None


def signature(stage: str, kernel: str) -> Signature:
    """The signature of ``kernel`` in ``kernels/<stage>.cl`` (read once per process)."""
    return _signature(kernel_dir(), stage, kernel)


def stages() -> list[str]:
    """The stem of every ``.cl`` file."""
    return sorted(p.stem for p in kernel_dir().glob("*.cl"))
