"""The camera of a frame: keyframes from the scene, or framed automatically on the forest. Below
both the simulation (level of detail sees the shot through it) and the outputs (the renderer, the
USD camera), so that neither side imports the other.

Conventions (written into every EXR, and used by the preview's overlays): world Y up; camera
space as in OpenGL and Nuke (the camera looks down -Z, +Y up, +X right); ``worldToNDC`` maps to
[-1, 1]^2 with +Y up; the field of view is horizontal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class CameraPose:
    position: np.ndarray   # (3,) m
    target: np.ndarray     # (3,) m
    fov: float             # deg, horizontal

    def world_to_camera(self) -> np.ndarray:
        """(4,4) float64: world -> camera (OpenGL: looking down -Z)."""
        f = self.target - self.position
        f = f / np.linalg.norm(f)
        up = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.999 else np.array([0.0, 0.0, 1.0])
        r = np.cross(f, up)
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ self.position
        return m

    def projection(self, width: int, height: int, near: float = 0.1, far: float = 10000.0) -> np.ndarray:
        """(4,4) OpenGL perspective for a horizontal fov."""
        sx = 1.0 / math.tan(math.radians(self.fov) / 2)
        sy = sx * width / height
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = sx, sy
        m[2, 2], m[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
        m[3, 2] = -1.0
        return m

    def world_to_ndc(self, width: int, height: int) -> np.ndarray:
        return self.projection(width, height) @ self.world_to_camera()


FRAME_FILL = 0.96  # share of the frame the forest's box fills on its binding axis


def auto_pose(points: np.ndarray, fov: float, azimuth: float, elevation: float, aspect: float) -> CameraPose:
    """Look at the forest (``points``: its vertices, or a sample of them) from ``azimuth`` and
    ``elevation`` (deg), from where it fills the frame: the frustum's left and right planes (or
    top and bottom, whichever needs the camera further back) touch the points, which are
    centred on the other axis (to about 1% of the frame: the centring is linear in the planes,
    not in the projection)."""
    points = np.asarray(points, np.float64)
    lo, hi = points.min(0), points.max(0)
    az, el = math.radians(azimuth), math.radians(elevation)
    view = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])  # towards the camera
    forward = -view
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    a, b, z = points @ right, points @ up, points @ forward
    tan_x = math.tan(math.radians(fov) / 2) * FRAME_FILL
    tan_y = math.tan(math.radians(fov) / 2) / aspect * FRAME_FILL
    # a camera at (ca, cb, cz) in these axes sees a point when |a - ca| <= tan_x (z - cz), and
    # likewise for b: each pair of planes touching the box fixes its centre and a depth
    depth = min(((a + tan_x * z).min() - (a - tan_x * z).max()) / (2 * tan_x),
                ((b + tan_y * z).min() - (b - tan_y * z).max()) / (2 * tan_y))
    ca = ((a - tan_x * (z - depth)).max() + (a + tan_x * (z - depth)).min()) / 2
    cb = ((b - tan_y * (z - depth)).max() + (b + tan_y * (z - depth)).min()) / 2
    position = ca * right + cb * up + depth * forward
    centre = (lo + hi) / 2
    return CameraPose(position, position + forward * float(np.linalg.norm(centre - position)), fov)


FRAMING_POINTS = 20000


def framing_points(topology) -> np.ndarray:
    """The rest vertices the automatic camera frames (an even sample, at most FRAMING_POINTS:
    the silhouette of a crown needs far fewer than its vertices)."""
    return framing_sample(np.concatenate([topology.leaf_rest_positions, topology.branch_rest_positions]))


def framing_sample(rest: np.ndarray) -> np.ndarray:
    """The sample :func:`framing_points` takes of the rest vertices (leaves, then branches), for
    callers that hold them before any topology exists (the level of detail's build)."""
    return rest[:: max(1, len(rest) // FRAMING_POINTS)]


def pose_at(camera, frame: float, points: np.ndarray, aspect: float) -> CameraPose:
    """The camera at ``frame``: linear between keyframes (held before the first and after the
    last), or framed automatically when the scene gives none."""
    keys = sorted(camera.keys, key=lambda k: k.frame)
    if not keys:
        return auto_pose(points, camera.fov, camera.azimuth, camera.elevation, aspect)
    if frame <= keys[0].frame or len(keys) == 1:
        k = keys[0] if frame <= keys[0].frame else keys[-1]
        return CameraPose(np.array(k.position, float), np.array(k.target, float), k.fov)
    if frame >= keys[-1].frame:
        k = keys[-1]
        return CameraPose(np.array(k.position, float), np.array(k.target, float), k.fov)
    for a, b in zip(keys, keys[1:]):
        if a.frame <= frame <= b.frame:
            t = (frame - a.frame) / (b.frame - a.frame) if b.frame > a.frame else 0.0
            # x + t (y - x): exactly x between equal keys, so a held camera is still to the bit
            lerp = lambda x, y: np.array(x, float) + t * (np.array(y, float) - np.array(x, float))
            return CameraPose(lerp(a.position, b.position), lerp(a.target, b.target), a.fov + t * (b.fov - a.fov))
    raise AssertionError("unreachable: keys are sorted")
