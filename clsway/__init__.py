"""clsway: forests that sway in wind an artist draws (Zhu et al.), simulated in OpenCL."""
__version__ = "0.1.0"

from .cache import Cache, CacheError, open_cache  # noqa: E402
from .jobs import simulate  # noqa: E402
from .noise import noise_series  # noqa: E402
from .runtime import DeviceError, get_runtime, list_devices  # noqa: E402
from .scene import (BoneSpec, ForestSpec, LatticeSpec, LeafSpec, NoiseSpec, Scene, SceneError, SceneInfo, TimeSpec,  # noqa: E402
                    TreeSpec, WindSpec, WindStageSpec, load_scene)
from .sim import Simulation, SimulationError  # noqa: E402
from .topology import Frame, Topology  # noqa: E402

__all__ = ["BoneSpec", "Cache", "CacheError", "DeviceError", "ForestSpec", "Frame", "LatticeSpec", "LeafSpec", "Scene",
           "SceneError", "SceneInfo", "Simulation", "SimulationError", "TimeSpec", "Topology", "TreeSpec", "get_runtime",
           "list_devices", "load_scene", "noise_series", "NoiseSpec", "open_cache", "simulate", "WindSpec",
           "WindStageSpec"]
