"""Every kernel parameter has a declared field of its name and dtype; every reference mirrors its
kernel's signature; the declarations drive allocation, checkpoints and the memory estimate."""
import importlib
import inspect
import re

import numpy as np
import pytest

from clsway import constants
from clsway.fields import Field, Scalar
from clsway.kernel_source import kernel_dir, parse_signatures, stages
from clsway.model import Model, Params, State
from clsway.stages.contacts import SCAN_BINDINGS
from clsway.stages.noise import BANKS

KERNELS = [(stage, name, sig) for stage in stages()
           for name, sig in parse_signatures(stage, (kernel_dir() / f"{stage}.cl").read_text()).items()]


def declared(stage: str, kernel: str) -> dict:
    """name -> dtype of everything a kernel of ``stage`` may bind."""
    out = {}
    for cls in (Model, State):
        for name, f in cls.FIELDS.items():
            out[name] = np.dtype(f.dtype)
            if f.double:
                out[f"{name}_next"] = out[f"{name}_prev"] = np.dtype(f.dtype)
    out.update({name: np.dtype(meta["dtype"]) for name, meta in Params.declared().items()})
    module = importlib.import_module(f"clsway.stages.{stage}")
    for name, decl in module.LAUNCH_ARGS.get(kernel, {}).items():
        assert isinstance(decl, (Field, Scalar))
        out[name] = np.dtype(decl.dtype)
    return out


def test_every_stage_has_a_module_and_a_reference():
    assert {s for s, _, _ in KERNELS} == {"bench", "branches", "collide", "contacts", "foliage", "forest", "lattice", "leaves", "noise", "watchdog",
                                          "wind"}
    for stage, name, _ in KERNELS:
        importlib.import_module(f"clsway.stages.{stage}")
        assert callable(getattr(importlib.import_module(f"clsway.reference.{stage}"), name)), name


@pytest.mark.parametrize("stage, name, sig", KERNELS, ids=[k[1] for k in KERNELS])
def test_every_parameter_is_declared_with_its_dtype(stage, name, sig):
    table = declared(stage, name)
    for p in sig.params:
        if stage == "noise" and p.name in ("noise_key", "noise_tree"):  # bound per bank
            targets = [bank.get(p.name) for bank in BANKS.values()]
            assert all(t in table and table[t] == p.dtype for t in targets), (p.name, targets)
            continue
        assert p.name in table, f"{name}: parameter {p.name} has no declared field, param or launch argument"
        assert table[p.name] == p.dtype, f"{name}: {p.name} is {p.ctype} in the kernel, declared {table[p.name]}"


@pytest.mark.parametrize("stage, name, sig", KERNELS, ids=[k[1] for k in KERNELS])
def test_scalars_then_inputs_then_outputs(stage, name, sig):
    kinds = [0 if not p.pointer else 1 if p.const else 2 for p in sig.params]
    assert kinds == sorted(kinds), f"{name}: scalars, then inputs (const), then outputs: {[p.name for p in sig.params]}"
    for p in sig.params:
        assert not (p.const and p.name.endswith("_next")), f"{name}: {p.name} is written, not read"


@pytest.mark.parametrize("stage, name, sig", KERNELS, ids=[k[1] for k in KERNELS])
def test_the_reference_mirrors_the_signature(stage, name, sig):
    fn = getattr(importlib.import_module(f"clsway.reference.{stage}"), name)
    names = [p.name for p in inspect.signature(fn).parameters.values() if p.default is inspect.Parameter.empty]
    assert names == ["count"] + [p.name for p in sig.params]


def test_every_declared_field_is_read_by_some_kernel():
    bound = {p.name for _, _, sig in KERNELS for p in sig.params}
    bound |= {target for bank in BANKS.values() for target in bank.values() if isinstance(target, str)}
    bound |= set(SCAN_BINDINGS.values())
    unused = [n for cls in (Model, State) for n in cls.FIELDS if n not in bound and f"{n}_next" not in bound]
    assert unused == [], f"declared but bound by no kernel: {unused}"


def test_constants_reach_the_kernels_as_defines():
    defines = dict(d.split("=") for d in constants.kernel_defines())
    assert float.fromhex(defines["FORCE_QUANTUM"][:-1]) == constants.FORCE_QUANTUM
    assert int(defines["LATTICE_LANES"]) == constants.LATTICE_LANES
    assert defines["WIND_KEY"] == "0x77696E64u" and int(defines["NOISE_KEY"][:-1], 16) == constants.NOISE_KEY
    source = "".join(p.read_text() for p in kernel_dir().glob("*.c*")) + (kernel_dir() / "common.h").read_text()
    for name in defines:
        assert f"#define {name}" not in source, f"{name} is defined in a kernel as well as in clsway.constants"


def test_a_kernel_without_the_defines_does_not_build(rt):
    """common.h refuses to compile without them: a kernel cannot silently use another value."""
    import pyopencl as cl
    source = '#include "common.h"\n__kernel void k(const int count) {}\n'
    with pytest.raises(cl.RuntimeError, match="clsway.constants"):
        cl.Program(rt.context, source).build(options=["-cl-std=CL1.2", "-I", str(kernel_dir())])


def test_memory_estimate_is_what_allocation_takes(rt):
    """The estimate comes from the declarations before anything exists; after the build every
    buffer holds exactly its declared bytes (padded to whole words, never empty)."""
    from sim_helpers import small_sim
    sim = small_sim(device=rt, wind=True, gust=1.0)
    allocated = 0
    for arrays in (sim.model, sim.state):
        for name, f in arrays.FIELDS.items():
            for buffer in [arrays._front[name]] + ([arrays._back[name]] if f.double else []):
                assert buffer.size == max((f.nbytes(sim.dims) + 3) // 4 * 4, 4), name
                allocated += f.nbytes(sim.dims)
    assert sim.memory_estimate["total"] == allocated
    assert set(sim.memory_estimate) - {"total", "device"} == {f.group for c in (Model, State) for f in c.FIELDS.values()}


def test_checkpoint_holds_every_state_field_but_scratch(rt):
    from sim_helpers import small_sim
    sim = small_sim(device=rt, wind=True)
    saved = sim.checkpoint()
    want = {n for n, f in State.FIELDS.items() if not f.scratch} | {f"{n}_prev" for n, f in State.FIELDS.items()
                                                                   if f.keep_previous} | {"counters", "version"}
    assert set(saved) == want
    for name, f in State.FIELDS.items():
        if not f.scratch:
            assert saved[name].shape == f.resolve(sim.dims) and saved[name].dtype == np.dtype(f.dtype)
    with pytest.raises(ValueError, match="checkpoint version 1"):
        sim.restore({**saved, "version": np.array(1)})
    with pytest.raises(ValueError, match="leaf_vertex_pos"):
        sim.restore({**saved, "leaf_vertex_pos": saved["leaf_vertex_pos"][:-1]})


BUILTINS_THAT_CALL = r"\b(vload\d+|vstore\d+|select|sqrt|length|dot|cross|normalize|fabs|fmax|fmin|min|max)\s*\("


def _code(source: str) -> str:
    return re.sub(r"/\*.*?\*/|//[^\n]*", "", source, flags=re.S)


def test_hot_kernels_use_the_inlined_helpers():
    """Where PoCL's built-in library was compiled for another CPU than the host's (haswell's
    against an AMD EPYC's znver3), a built-in stays a call per lane: the lattice, leaves and
    wind-gather kernels ran 1.2-1.7x slower so. Every load and store goes through common.h's
    helpers, and the per-step stages call no built-in of that kind at all (wind_advance's normalize,
    cross and fmax had made the wind's warm-up and steps 1.1-1.4x slower)."""
    for path in sorted(kernel_dir().glob("*.cl")):
        assert not re.search(r"\b(vload|vstore)\d+\s*\(", _code(path.read_text())), path.name
    for stage in ("lattice", "leaves", "wind"):
        found = re.findall(BUILTINS_THAT_CALL, _code((kernel_dir() / f"{stage}.cl").read_text()))
        assert not found, (stage, found)
    gather = _code((kernel_dir() / "collide.cl").read_text()).split("void collide_gather")[1]
    assert not re.findall(BUILTINS_THAT_CALL, gather)
