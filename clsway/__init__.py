"""clsway: forests that sway in wind an artist draws (Zhu et al.), simulated in OpenCL.

The names below load on first use (PEP 562), so that ``import clsway`` and ``import
clsway.scene`` pull in no device code: pyopencl loads with the first Simulation or runtime call.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "BoneSpec": "scene", "ForestSpec": "scene", "LatticeSpec": "scene", "LeafSpec": "scene", "NoiseSpec": "scene",
    "Scene": "scene", "SceneInfo": "scene", "TimeSpec": "scene", "TreeSpec": "scene", "WindSpec": "scene",
    "WindStageSpec": "scene", "load_scene": "scene",
    "ClswayError": "errors", "SceneError": "errors", "DeviceError": "errors", "CacheError": "errors",
    "SimulationError": "errors",
    "Cache": "cache", "open_cache": "cache",
    "Frame": "topology", "Topology": "topology",
    "simulate": "jobs",
    "Simulation": "sim",
    "noise_series": "stages.noise",
    "get_runtime": "runtime", "list_devices": "runtime",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'clsway' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
