"""The rendered leaves of one frame, placed on the backend (kernels/foliage.cl): the renderer's
foliage (render/foliage.py) holds the per-leaf constants, this module holds them on the device
and places a frame into a float32 host array, the buffer Mitsuba then takes as it is."""
from __future__ import annotations

import numpy as np

from ..fields import Field, Scalar

LAUNCH_ARGS = {"foliage_place": {
    "copies": Scalar(np.int32, "", "rendered leaves per simulated leaf, C"),
    "vertex_count": Scalar(np.int32, "", "simulated leaf vertices, N"),
    "camera_x": Scalar(np.float32, "m", "camera position (x)"),
    "camera_y": Scalar(np.float32, "m", "camera position (y)"),
    "camera_z": Scalar(np.float32, "m", "camera position (z)"),
    "focal_px": Scalar(np.float32, "pixels", "focal length"),
    "lod_pixels": Scalar(np.float32, "pixels", "render.leaf_lod_pixels; 0: no level of detail"),
    "foliage_leaf_start": Field(("leaves+1",), np.int32, "", "first entry of each leaf in foliage_vertex_order", "foliage"),
    "foliage_vertex_order": Field(("leaf_vertices",), np.int32, "", "the leaf vertices, leaf after leaf", "foliage"),
    "foliage_vertex_mid": Field(("leaf_vertices",), np.int32, "", "the vertex the outline draws it towards", "foliage"),
    "foliage_vertex_keep": Field(("leaf_vertices",), np.float32, "", "share of its distance from it kept", "foliage"),
    "foliage_vertex_weight": Field(("leaf_vertices",), np.float32, "", "share of its leaf's anchor", "foliage"),
    "foliage_leaf_tip": Field(("leaves",), np.int32, "", "the vertex the leaf's frame points to", "foliage"),
    "foliage_leaf_side": Field(("leaves",), np.int32, "", "the vertex that gives the frame its width", "foliage"),
    "foliage_leaf_size": Field(("leaves",), np.float32, "", "drawn against simulated size", "foliage"),
    "foliage_leaf_length": Field(("leaves",), np.float32, "m", "anchor to tip as drawn", "foliage"),
    "foliage_copy_turn": Field(("copies-1", "leaves", 9), np.float32, "", "turn times scale, leaf frame", "foliage"),
    "foliage_copy_offset": Field(("copies-1", "leaves", 3), np.float32, "m", "move in the leaf frame", "foliage"),
    "foliage_copy_area": Field(("copies-1", "leaves"), np.float32, "", "scale squared", "foliage"),
    "foliage_simulated_pos": Field(("leaf_vertices", 3), np.float32, "m", "the frame's simulated leaf vertices", "foliage"),
    "foliage_pos": Field(("copies*leaf_vertices", 3), np.float32, "m", "out: the rendered leaf vertices", "foliage"),
}}
CONSTANTS = ("foliage_leaf_start", "foliage_vertex_order", "foliage_vertex_mid", "foliage_vertex_keep",
             "foliage_vertex_weight", "foliage_leaf_tip", "foliage_leaf_side", "foliage_leaf_size", "foliage_leaf_length",
             "foliage_copy_turn", "foliage_copy_offset", "foliage_copy_area")


class Placement:
    """The per-leaf constants on ``backend``, uploaded once (``constants``: CONSTANTS -> arrays),
    and the frame's input and output buffers where the backend is a device."""

    def __init__(self, backend, copies: int, constants: dict):
        self.backend, self.copies = backend, int(copies)
        self.leaves = len(constants["foliage_leaf_start"]) - 1
        self.vertex_count = len(constants["foliage_vertex_order"])
        self.host = backend.name == "numpy"  # the twin writes the host array itself
        self.buffers = {name: backend.upload(np.ascontiguousarray(constants[name], LAUNCH_ARGS["foliage_place"][name].dtype))
                        for name in CONSTANTS}
        if not self.host:
            self.buffers["foliage_simulated_pos"] = backend.zeros((self.vertex_count, 3), np.float32)
            self.buffers["foliage_pos"] = backend.zeros((self.copies * self.vertex_count, 3), np.float32)


def foliage_place(placement: Placement, simulated: np.ndarray, out: np.ndarray, camera=(0.0, 0.0, 0.0),
                  focal_px: float = 0.0, lod_pixels: float = 0.0) -> None:
    """Write one frame's rendered leaf vertices (C*N, 3) float32 into ``out`` from its simulated
    ones (N, 3); ``lod_pixels`` 0: every copy whole."""
    backend, b = placement.backend, dict(placement.buffers)
    simulated = np.ascontiguousarray(simulated, np.float32)
    if placement.host:
        b["foliage_simulated_pos"], b["foliage_pos"] = simulated, out
    else:
        backend.write(b["foliage_simulated_pos"], simulated)
    backend.launch("foliage", "foliage_place", placement.leaves, copies=placement.copies,
                   vertex_count=placement.vertex_count, camera_x=float(camera[0]), camera_y=float(camera[1]),
                   camera_z=float(camera[2]), focal_px=float(focal_px), lod_pixels=float(lod_pixels), **b)
    if not placement.host:
        backend.download_into(b["foliage_pos"], out)
        backend.finish()
