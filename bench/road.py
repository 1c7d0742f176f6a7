"""Which trees stand on the wind road, for the benchmarks that judge it (bench/motion.py per band
of distance, bench/visibility.py per screen tile): a tree's distance from the first wind path is
its trunk's, to the path spline, across it on the ground."""
from __future__ import annotations

import numpy as np

from clsway.path import WindPath

ROAD_M = 4.0   # a tree nearer the path than this stands on the road
OFF_M = 20.0   # one farther than this is off it (the default forest has none over 20 m)


def first_path(scene) -> WindPath | None:
    """The scene's first wind path; None without a wind."""
    if not scene.wind:
        return None
    return WindPath(np.asarray(scene.wind[0].points, np.float64), scene.wind[0].kind)


def tree_distances(path: WindPath, topology) -> tuple[np.ndarray, np.ndarray]:
    """(T,) m from each trunk to ``path`` (across it, on the ground) and (T,) the arc length (m) of
    the nearest path point."""
    base = topology.tree_transform.reshape(-1, 3, 4)[:, :, 3].astype(np.float64)
    level = np.column_stack([base[:, 0], np.full(len(base), path.points[0, 1]), base[:, 2]])
    arc = path.closest(level)
    nearest = path.position(arc)
    flat = lambda x: x * [1.0, 0.0, 1.0]
    return np.linalg.norm(flat(base) - flat(nearest), axis=1), arc
