"""clsway: forests that sway in wind an artist draws (Zhu et al.), simulated in OpenCL.

The names below load on first use (PEP 562), so that ``import clsway`` and ``import
clsway.scene`` pull in no device code: pyopencl loads with the first Simulation or runtime call.
"""
from __future__ import annotations

import importlib
import importlib.util

__version__ = "0.1.0"

_LAZY = {
    "ForestSpec": "scene", "LatticeSpec": "scene", "LeafSpec": "scene", "NoiseSpec": "scene",
    "Scene": "scene", "SceneInfo": "scene", "TimeSpec": "scene", "TreeSpec": "scene", "WindSpec": "scene",
    "WindStageSpec": "scene", "load_scene": "scene", "BoneSpec": "scene", "ContactSpec": "scene",
    "RenderSpec": "scene", "CameraSpec": "scene", "CameraKey": "scene", "LodSpec": "scene",
    "ClswayError": "errors", "SceneError": "errors", "DeviceError": "errors", "CacheError": "errors",
    "SimulationError": "errors", "UsdError": "errors",
    "export_usd": "usd",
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
    if module is None:  # a submodule, e.g. clsway.cache: loaded on first use too
        if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f".{name}", __name__)
        raise AttributeError(f"module 'clsway' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
