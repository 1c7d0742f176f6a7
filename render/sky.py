"""The sky dome: a blue gradient, deep at the zenith and pale and hazy at the horizon, as a
function of elevation only. The renderer lights the scene with it (an environment map) and the
preview paints it behind alpha-0 pixels, so both see the same sky."""
from __future__ import annotations

import numpy as np

ZENITH = np.array([0.30, 0.46, 0.85])
HORIZON = np.array([0.78, 0.84, 0.92])
BELOW = np.array([0.35, 0.36, 0.33])  # beyond the ground plane's edge: a dim haze, never black


def radiance(up: np.ndarray, intensity: float) -> np.ndarray:
    """Linear RGB radiance (..., 3) for the Y components ``up`` (..., ) of unit view directions."""
    up = np.asarray(up, np.float64)[..., None]
    t = np.clip(up, 0.0, 1.0) ** 0.45
    above = HORIZON + (ZENITH - HORIZON) * t
    below = HORIZON + (BELOW - HORIZON) * np.clip(-up * 6.0, 0.0, 1.0)
    return intensity * np.where(up >= 0, above, below)


def latlong(intensity: float, width: int = 256, height: int = 128) -> np.ndarray:
    """(height, width, 3) float32 lat-long image, row 0 at the zenith (+Y), for an envmap."""
    elevation = np.pi / 2 - (np.arange(height) + 0.5) / height * np.pi
    row = radiance(np.sin(elevation), intensity)
    return np.ascontiguousarray(np.broadcast_to(row[:, None, :], (height, width, 3)), np.float32)


def view_up(world_to_ndc: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) Y component of each pixel's view direction, from the camera's worldToNDC matrix."""
    inv = np.linalg.inv(np.asarray(world_to_ndc, np.float64))
    x = (np.arange(width) + 0.5) / width * 2 - 1
    y = 1 - (np.arange(height) + 0.5) / height * 2
    X, Y = np.meshgrid(x, y)
    def unproject(z):
        p = np.stack([X, Y, np.full_like(X, z), np.ones_like(X)], -1) @ inv.T
        return p[..., :3] / p[..., 3:4]
    d = unproject(1.0) - unproject(-1.0)
    return d[..., 1] / np.linalg.norm(d, axis=-1)
