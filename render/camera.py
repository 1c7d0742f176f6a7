"""Pixels of a rendered frame: world points through the ``worldToNDC`` matrix written into every
EXR (clsway.camera's conventions), for the motion vectors and the preview's overlays."""
from __future__ import annotations

import numpy as np


def project(points: np.ndarray, world_to_ndc: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(n,2) pixel coordinates (x right, y down, pixel centres at .5) and (n,) in-front flags of
    world points, through a (4,4) worldToNDC matrix (as written into every EXR)."""
    p = np.c_[np.asarray(points, np.float64), np.ones(len(points))] @ np.asarray(world_to_ndc, np.float64).T
    front = p[:, 3] > 1e-6
    ndc = p[:, :2] / np.where(front, p[:, 3], 1.0)[:, None]
    return np.column_stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height]), front
