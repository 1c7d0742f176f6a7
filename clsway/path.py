"""Wind paths as an artist draws them, and the collision space around one (the paper's eq. 6).

Geometry only, on the host: no device code. A path interpolates its control points with a
centripetal Catmull-Rom spline (Yuksel et al. 2011: knot spacing |P_i+1 - P_i|^0.5, which neither
cusps nor loops within a segment, unlike the uniform one) or joins them with straight segments.
Kernels do not evaluate the spline: they read a table of positions and unit tangents at uniform
arc-length spacing (:meth:`WindPath.table`), so that a wind particle carrying its arc length s
finds its place and direction by one lookup.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import PathError

__all__ = ["PathError", "WindPath", "collision_space"]

SAMPLES_PER_SEGMENT = 64


def catmull_rom_segment(p0, p1, p2, p3, t, alpha):
    """Barry-Goldman pyramidal form of one Catmull-Rom segment, t in [0,1] (array)."""
    def knot(ti, a, b):
        return ti + max(float(np.linalg.norm(b - a)) ** alpha, 1e-12)

    t0 = 0.0
    t1 = knot(t0, p0, p1)
    t2 = knot(t1, p1, p2)
    t3 = knot(t2, p2, p3)
    u = (t1 + (t2 - t1) * t)[:, None]
    a1 = (t1 - u) / (t1 - t0) * p0 + (u - t0) / (t1 - t0) * p1
    a2 = (t2 - u) / (t2 - t1) * p1 + (u - t1) / (t2 - t1) * p2
    a3 = (t3 - u) / (t3 - t2) * p2 + (u - t2) / (t3 - t2) * p3
    b1 = (t2 - u) / (t2 - t0) * a1 + (u - t0) / (t2 - t0) * a2
    b2 = (t3 - u) / (t3 - t1) * a2 + (u - t1) / (t3 - t1) * a3
    return (t2 - u) / (t2 - t1) * b1 + (u - t1) / (t2 - t1) * b2


@dataclass
class WindPath:
    """A drawn wind path through ``points`` (N,3) m; ``kind`` is ``"catmull-rom"`` or ``"linear"``."""

    points: np.ndarray
    kind: str = "catmull-rom"

    def __post_init__(self):
        p = np.asarray(self.points, np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise PathError(f"a wind path needs points of 3 coordinates, got shape {p.shape}")
        if len(p) < 2:
            raise PathError(f"a wind path needs at least 2 points, got {len(p)}")
        if not np.all(np.isfinite(p)):
            raise PathError("a wind path's points must be finite")
        if self.kind not in ("catmull-rom", "linear"):
            raise PathError(f"wind path kind must be 'catmull-rom' or 'linear', got {self.kind!r}")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]  # repeated points carry no direction
        if len(p) < 2:
            raise PathError("a wind path has zero length: all its points coincide")
        self.points = p
        self._dense = self._sample()
        steps = np.linalg.norm(np.diff(self._dense, axis=0), axis=1)
        self._arc = np.concatenate([[0.0], np.cumsum(steps)])

    def _sample(self) -> np.ndarray:
        p = self.points
        if self.kind == "linear" or len(p) == 2:
            t = np.linspace(0, 1, SAMPLES_PER_SEGMENT + 1)[:-1]
            parts = [p[i] + (p[i + 1] - p[i]) * t[:, None] for i in range(len(p) - 1)]
            return np.concatenate(parts + [p[-1:]])
        ext = np.concatenate([[2 * p[0] - p[1]], p, [2 * p[-1] - p[-2]]])  # reflected end points
        t = np.linspace(0, 1, SAMPLES_PER_SEGMENT + 1)[:-1]
        parts = [catmull_rom_segment(ext[i], ext[i + 1], ext[i + 2], ext[i + 3], t, 0.5) for i in range(len(p) - 1)]
        return np.concatenate(parts + [p[-1:]])

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return float(self._arc[-1])

    def position(self, s) -> np.ndarray:
        """(n,3) points at arc lengths s (m), clamped to [0, length]."""
        s = np.clip(np.atleast_1d(np.asarray(s, np.float64)), 0.0, self.length)
        return np.stack([np.interp(s, self._arc, self._dense[:, k]) for k in range(3)], 1)

    def tangent(self, s) -> np.ndarray:
        """(n,3) unit tangents at arc lengths s (m), by central differences on the dense samples."""
        s = np.clip(np.atleast_1d(np.asarray(s, np.float64)), 0.0, self.length)
        ds = max(self.length / (len(self._dense) - 1), 1e-9)
        d = self.position(np.minimum(s + ds, self.length)) - self.position(np.maximum(s - ds, 0.0))
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def table(self, spacing: float) -> tuple[np.ndarray, np.ndarray, float]:
        """What the kernels read: positions (M,3) and unit tangents (M,3) float32 every ``spacing``
        metres of arc from the start (the last entry at the end), and the spacing actually used."""
        if not spacing > 0:
            raise PathError(f"table spacing must be > 0, got {spacing}")
        n = max(int(np.ceil(self.length / spacing)), 1)
        s = np.linspace(0.0, self.length, n + 1)
        return self.position(s).astype(np.float32), self.tangent(s).astype(np.float32), float(self.length / n)

    def closest(self, x) -> np.ndarray:
        """Arc length (n,) of the point of the path nearest to each of the points x (n,3)."""
        x = np.atleast_2d(np.asarray(x, np.float64))
        d = np.linalg.norm(x[:, None, :] - self._dense[None, :, :], axis=2)
        return self._arc[np.argmin(d, axis=1)]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned extent of the curve itself (not only of its control points)."""
        return self._dense.min(0), self._dense.max(0)


def collision_space(path: WindPath, a: float, b: float, tallest_box: float, literal: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The paper's eq. 6: the spline's extent widened by extent/a in x and z and by b * H_b in y
    (H_b: the tallest tree box inside the space). Returns (min, max) (3,) m.

    Improved fidelity (``literal=False``) widens x and z both by the larger of the two horizontal
    extents / a: read literally, eq. 6 gives a straight path along x a space of zero depth in z,
    which no wind particle that drifts sideways could hit anything in (docs/method.md, eq. 6)."""
    if not a > 0:
        raise PathError(f"collision space: a must be > 0, got {a}")
    if b < 0 or tallest_box < 0:
        raise PathError(f"collision space: b and H_b must be >= 0, got {b}, {tallest_box}")
    lo, hi = path.bounds
    extent = hi - lo
    if literal:  # fidelity "paper": each of x and z by its own extent
        grow = np.array([extent[0] / a, b * tallest_box, extent[2] / a])
    else:
        horizontal = max(extent[0], extent[2]) / a
        grow = np.array([horizontal, b * tallest_box, horizontal])
    return lo - grow, hi + grow
