"""clsway.render: path-traced EXR sequences of a simulated forest (Mitsuba 3), and previews.

    from clsway.render import render_sequence
    render_sequence("scenes/forest.toml", "out/forest_cache", "out/forest.####.exr", frames="1-48")

The render loop lives in :mod:`.sequence`, the Mitsuba scene in :mod:`.mitsuba_adapter` and its
AOV integrator in :mod:`.mitsuba_aov` (the only modules that import Mitsuba), the EXR writer in
:mod:`.exr`, previews in :mod:`.preview`. This module only re-exports.
"""
from clsway.camera import CameraPose
from clsway.errors import ExrError

from .exr import frame_path, read_exr
from .sequence import BACKGROUND_Z, WIND_MATTE_SCALE, RenderStats, frame_seed, render_sequence

__all__ = ["BACKGROUND_Z", "CameraPose", "ExrError", "RenderStats", "WIND_MATTE_SCALE", "frame_path", "frame_seed",
           "read_exr", "render_sequence"]
