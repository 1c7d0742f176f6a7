"""The scene in plan, computed by the project's own code: the forest as it is built (placement,
templates), the camera, and every wind path from :class:`clsway.path.WindPath` (the page never
evaluates a spline), with the road's width, its collision space (eq. 6) and the trees it reaches.
The editor's plan view draws it and ``clsway layout`` writes its forest as USD proxies: it lives
below both, so that the USD export never loads the editor."""
from __future__ import annotations

import math

import numpy as np

from .forest import build_forest, build_templates
from .path import WindPath, collision_space

CURVE_SPACING = 0.25   # m of arc between the curve samples the page draws
OUTLINE_POINTS = 24    # vertices of a crown's outline


def _hull(xz: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain) of (n,2) points, counter-clockwise."""
    pts = np.unique(np.round(xz, 4), axis=0)
    if len(pts) < 3:
        return pts
    def turns_left(o, a, b) -> bool:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]) > 0

    def half(points):
        out = []
        for p in points:
            while len(out) >= 2 and not turns_left(out[-2], out[-1], p):
                out.pop()
            out.append(p)
        return out
    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _outline(hull: np.ndarray, n: int = OUTLINE_POINTS) -> np.ndarray:
    """The hull resampled to ``n`` vertices by angle about its centroid (the page draws a polygon)."""
    if len(hull) < 3:
        return hull
    c = hull.mean(0)
    angle = np.arctan2(hull[:, 1] - c[1], hull[:, 0] - c[0])
    radius = np.linalg.norm(hull - c, axis=1)
    order = np.argsort(angle)
    a, r = angle[order], radius[order]
    want = np.linspace(-math.pi, math.pi, n, endpoint=False)
    rr = np.interp(want, np.concatenate([a - 2 * math.pi, a, a + 2 * math.pi]), np.tile(r, 3))
    return c + np.column_stack([np.cos(want), np.sin(want)]) * rr[:, None]


def forest_plan(scene) -> dict:
    """Per tree: trunk position (x, z), trunk radius, crown outline (x, z polygon), crown bottom
    and top heights (m); the ground area; per template, what it was built from."""
    forest = build_forest(scene)
    shapes = []
    for t in forest.templates:
        leaf = np.asarray(t.leaf_vertex_rest, np.float64)
        branch = np.asarray(t.branch_vertex_rest, np.float64)
        crown = leaf if len(leaf) else branch
        low = branch[branch[:, 1] < 0.3] if len(branch) else branch
        shapes.append({"outline": _outline(_hull(crown[:, [0, 2]])), "bottom": float(crown[:, 1].min()),
                       "top": float(max(crown[:, 1].max(), branch[:, 1].max() if len(branch) else 0.0)),
                       "trunk": float(np.hypot(low[:, 0], low[:, 2]).max()) if len(low) else 0.2})
    species = build_templates(scene)[1]  # the species of each template (built once: they are cached)
    trees = []
    for i, k in enumerate(forest.tree_template):
        m = forest.tree_transform[i].reshape(3, 4).astype(np.float64)
        shape, s = shapes[int(k)], float(forest.tree_scale[i])
        o = shape["outline"]
        world = np.column_stack([o[:, 0], np.zeros(len(o)), o[:, 1]]) @ m[:, :3].T + m[:, 3]
        trees.append({"index": i, "x": float(m[0, 3]), "z": float(m[2, 3]), "trunk": shape["trunk"] * s,
                      "outline": world[:, [0, 2]].round(3).tolist(), "bottom": shape["bottom"] * s, "top": shape["top"] * s,
                      "species": scene.trees[species[int(k)]].name or scene.trees[species[int(k)]].preset})
    w, d = scene.forest.area
    return {"trees": trees, "area": [float(w), float(d)], "camera": camera_plan(scene)}


def camera_plan(scene) -> list[dict]:
    """The scene's camera keys (position, target, horizontal fov) with their frustum's two edges
    on the ground plane (x, z), 120 m long; empty when the camera is framed automatically."""
    out = []
    for key in sorted(scene.camera.keys, key=lambda k: k.frame):
        p, t = np.array(key.position, float), np.array(key.target, float)
        d = (t - p)[[0, 2]]
        if np.linalg.norm(d) < 1e-9:
            continue
        d /= np.linalg.norm(d)
        half = math.radians(key.fov) / 2
        edges = [(p[[0, 2]] + 120.0 * np.array([d[0] * math.cos(a) - d[1] * math.sin(a),
                                                d[0] * math.sin(a) + d[1] * math.cos(a)])).tolist() for a in (-half, half)]
        out.append({"frame": key.frame, "position": p.tolist(), "target": t.tolist(), "fov": key.fov, "edges": edges})
    return out


def stream_radius(spec, arc: np.ndarray) -> np.ndarray:
    """(n,) m: how wide stage 1's stream is at arc length ``arc``: half the birth disc plus its
    cone's spread (each particle keeps its angle to the path), as far as stage 1 lives."""
    first = spec.stages[0]
    reach = (spec.speed + spec.speed_jitter) * first.lifetime
    r = 0.5 * spec.width + spec.radius + np.asarray(arc) * math.tan(math.radians(first.cone))
    return np.where(np.asarray(arc) <= reach, r, 0.0)


def wind_plan(scene, trees: list[dict]) -> list[dict]:
    """Per wind: its curve (positions every CURVE_SPACING m of arc, from WindPath), the road's
    half-width along it, its collision space (eq. 6, with H_b the tallest tree inside), and the
    trees whose boxes meet that space (``inside``) and whose crowns the stage-1 stream reaches
    (``reached``)."""
    paper = scene.scene.fidelity == "paper"
    out = []
    xz = np.array([[t["x"], t["z"]] for t in trees]) if trees else np.zeros((0, 2))
    outlines = [np.array(t["outline"]) for t in trees]
    lo_xz = np.array([o.min(0) for o in outlines]) if trees else np.zeros((0, 2))
    hi_xz = np.array([o.max(0) for o in outlines]) if trees else np.zeros((0, 2))
    crown_r = np.array([np.linalg.norm(o - c, axis=1).max() for o, c in zip(outlines, xz)]) if trees else np.zeros(0)
    top = np.array([t["top"] for t in trees])
    bottom = np.array([t["bottom"] for t in trees])
    for w, spec in enumerate(scene.wind):
        path = WindPath(np.asarray(spec.points, np.float64), spec.kind)
        positions, tangents, spacing = path.table(CURVE_SPACING)
        arc = np.arange(len(positions)) * spacing
        radius = stream_radius(spec, arc)
        x_lo, x_hi = collision_space(path, spec.a, 0.0, 0.0, literal=paper)
        meets = ((hi_xz[:, 0] >= x_lo[0]) & (lo_xz[:, 0] <= x_hi[0]) & (hi_xz[:, 1] >= x_lo[2]) & (lo_xz[:, 1] <= x_hi[2]))
        tallest = float(top[meets].max()) if meets.any() else 0.0
        s_lo, s_hi = collision_space(path, spec.a, spec.b, tallest, literal=paper)
        inside = ((hi_xz[:, 0] >= s_lo[0]) & (lo_xz[:, 0] <= s_hi[0]) & (hi_xz[:, 1] >= s_lo[2]) & (lo_xz[:, 1] <= s_hi[2])
                  & (top >= s_lo[1]) & (bottom <= s_hi[1]))
        reached = np.zeros(len(trees), bool)
        live = radius > 0
        if live.any() and len(trees):
            p, r = positions[live].astype(np.float64), radius[live]
            flat = np.linalg.norm(xz[:, None, :] - p[None, :, [0, 2]], axis=2)   # (T, samples)
            near = flat < (r[None, :] + 0.8 * crown_r[:, None])
            height = (p[None, :, 1] + r[None, :] >= bottom[:, None]) & (p[None, :, 1] - r[None, :] <= top[:, None])
            reached = np.any(near & height, axis=1)
        crowns = []
        if len(trees):
            flat = np.linalg.norm(xz[:, None, :] - positions[None, :, [0, 2]].astype(np.float64), axis=2)
            nearest = flat.argmin(1)
            for t in np.flatnonzero(flat[np.arange(len(trees)), nearest] < radius[nearest] + 2.0 * crown_r):
                crowns.append({"tree": int(t), "arc": round(float(arc[nearest[t]]), 2), "bottom": round(float(bottom[t]), 2),
                               "top": round(float(top[t]), 2)})
        out.append({"index": w, "curve": positions.round(3).tolist(), "tangent": tangents[::8].round(3).tolist(),
                    "spacing": spacing, "length": path.length, "radius": radius.round(3).tolist(),
                    "space": {"lo": s_lo.tolist(), "hi": s_hi.tolist()}, "crowns": crowns,
                    "inside": np.flatnonzero(inside).tolist(), "reached": np.flatnonzero(reached).tolist()})
    return out
