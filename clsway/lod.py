"""Level of detail for speed (docs/method.md, "Level of detail"): per tree, the coarsest lattice
whose full-resolution voxel edge stays under ``lod.pixels`` on screen in every frame of the shot.

A tree at level L has a lattice of edge 2^L h (about 8^L times fewer voxel particles) and carries
its leaves rigidly with their twigs. The level is chosen once for the whole of ``time.frames``
(the finest any frame needs), so it never changes within a shot: nothing pops, and a frame range
split over farm machines gets the same levels. Trees outside the view in every frame (they may
still cast shadows into it) take ``lod.max_level``.
"""
from __future__ import annotations

import math

import numpy as np

from .camera import pose_at

NEAR = 0.1  # m: a box nearer than this to the camera plane is seen at full resolution


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(T,8,3) corners of (T,3) axis-aligned boxes."""
    pick = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], bool)
    return np.where(pick[None], hi[:, None, :], lo[:, None, :])


def frame_levels(pose, width: int, height: int, tree_lo: np.ndarray, tree_hi: np.ndarray, tree_h: np.ndarray,
                 pixels: float, max_level: int) -> np.ndarray:
    """(T,) int32 levels one camera pose allows: the largest L <= max_level with 2^L x (the voxel
    edge's size on screen at the box's nearest depth) under ``pixels``; max_level outside the view.
    The size is taken at the smallest depth of the box's corners: never smaller than any of its
    points' (conservative: a tree may stay finer than it needs, never coarser)."""
    corners = box_corners(np.asarray(tree_lo, np.float64), np.asarray(tree_hi, np.float64))
    w2c = pose.world_to_camera()
    cam = corners @ w2c[:3, :3].T + w2c[:3, 3]
    depth = -cam[..., 2]
    tan_x = math.tan(math.radians(pose.fov) / 2)
    tan_y = tan_x * height / width
    outside = (np.all(depth <= NEAR, axis=1)
               | np.all(cam[..., 0] > tan_x * depth, axis=1) | np.all(cam[..., 0] < -tan_x * depth, axis=1)
               | np.all(cam[..., 1] > tan_y * depth, axis=1) | np.all(cam[..., 1] < -tan_y * depth, axis=1))
    focal = 0.5 * width / tan_x  # pixels per unit of x / depth
    nearest = depth.min(axis=1)
    with np.errstate(divide="ignore"):
        size = np.where(nearest > NEAR, np.asarray(tree_h, np.float64) * focal / np.maximum(nearest, NEAR), np.inf)
        ratio = np.where(size > 0, pixels / size, np.inf)
        level = np.where(ratio > 1.0, np.ceil(np.log2(np.maximum(ratio, 1.0))) - 1, 0.0)
    level = np.clip(level, 0, max_level).astype(np.int32)
    return np.where(outside, max_level, level).astype(np.int32)


def tree_levels(scene, tree_lo: np.ndarray, tree_hi: np.ndarray, tree_h: np.ndarray,
                framing_points=None) -> np.ndarray:
    """(T,) int32 level of every tree for the scene's shot (all zero with ``lod.enabled`` off).
    ``tree_lo``, ``tree_hi``: (T,3) world boxes of the full-resolution lattices; ``tree_h``: (T,)
    their voxel edges (m); ``framing_points``: a callable giving the points the automatic camera
    frames (clsway.camera.framing_points), called only when the scene has no camera keys."""
    spec = scene.lod
    count = len(tree_h)
    if not spec.enabled or spec.max_level == 0 or count == 0:
        return np.zeros(count, np.int32)
    width, height = scene.render.resolution
    points = framing_points() if not scene.camera.keys and framing_points is not None else None
    level = np.full(count, spec.max_level, np.int32)
    for frame in scene.frame_list:
        pose = pose_at(scene.camera, frame, points, width / height)
        level = np.minimum(level, frame_levels(pose, width, height, tree_lo, tree_hi, tree_h, spec.pixels, spec.max_level))
    return level


def link_scale(level: np.ndarray) -> np.ndarray:
    """(T,) float32 multiplier of k_link at each level: 4^-L. A link's force per unit mass is
    k_link times its change of length, so a lattice of edge 2^L h with k_link / 4^L has the same
    stiffness per metre (k_link h^2 in the continuum): a force field in metres (the wind's) bends
    it as it bends the full lattice."""
    return (0.25 ** np.asarray(level, np.float64)).astype(np.float32)


# Per level. With the same stiffness per metre a coarse lattice averages each particle's noise
# over fewer neighbours (8^L fewer within a link's reach), so the same amplitude sways it more:
# measured on scenes/single_tree.toml's broadleaf over 12.5 s (python bench/lod.py), the leaves'
# RMS displacement 1.53x at level 1 and 3.97x at level 2; these take it back to level 0's.
# Levels beyond 2 are not calibrated (lod.max_level stops at 2).
NOISE_SCALE = (1.0, 0.65, 0.25)


def noise_scale(level: np.ndarray) -> np.ndarray:
    """(T,) float32 multiplier of the noise amplitude at each level (see NOISE_SCALE)."""
    return np.asarray(NOISE_SCALE, np.float32)[np.asarray(level, np.int64)]
