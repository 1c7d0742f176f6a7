"""Wind paths drawn in a DCC: a USD curve (`[[wind]] curve = "road.usda"`, optionally `prim`) read
and turned into the control points of our centripetal Catmull-Rom spline.

What is read: ``BasisCurves`` (linear; cubic ``catmullRom``, ``bspline`` and ``bezier``, wrap
``nonperiodic`` or ``pinned``) and ``NurbsCurves``, one curve of one prim, with the prim's
transform, the stage's ``metersPerUnit`` (an unauthored one is refused: USD's fallback is
centimetres, and guessing would make a road a hundredth of its size) and ``upAxis`` (Z up is
turned to our Y up: (x, y, z) -> (x, z, -y), as Blender's and Maya's exports need). The curve is
evaluated densely with its own basis and fitted with control points on it until our spline
through them stays within ``TOLERANCE`` of it everywhere (a linear curve keeps its points and
becomes a ``linear`` path). Closed (periodic) curves, several curves where no prim is named or a
prim holds several, and animated curves (read at their first time) get clear errors or a warning.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneError
from .path import WindPath

TOLERANCE = 0.02   # m: the fitted spline's worst distance from the drawn curve
DENSE = 0.01       # m: spacing of the samples both curves are compared on
MAX_POINTS = 400


@dataclass
class ImportedCurve:
    points: np.ndarray   # (n,3) m, world, Y up
    kind: str            # "catmull-rom" or "linear"
    deviation: float     # m: the worst distance of our spline from the drawn curve
    prim: str            # the prim read
    source_kind: str     # e.g. "BasisCurves cubic bezier", "NurbsCurves order 4"


def _bezier(cv: np.ndarray, samples: int = 64) -> np.ndarray:
    n = (len(cv) - 1) // 3
    if n < 1 or len(cv) != 3 * n + 1:
        raise ValueError(f"a cubic bezier curve needs 3n + 1 points, got {len(cv)}")
    t = np.linspace(0, 1, samples, endpoint=False)[:, None]
    parts = []
    for k in range(n):
        p0, p1, p2, p3 = cv[3 * k: 3 * k + 4]
        parts.append((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2 + t ** 3 * p3)
    return np.concatenate(parts + [cv[-1:]])


def _uniform(cv: np.ndarray, basis: str, samples: int = 64) -> np.ndarray:
    """Uniform cubic B-spline or Catmull-Rom over consecutive windows of 4 points (vstep 1)."""
    if basis == "bspline":
        M = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]]) / 6.0
    else:
        M = np.array([[-1, 3, -3, 1], [2, -5, 4, -1], [-1, 0, 1, 0], [0, 2, 0, 0]]) / 2.0
    t = np.linspace(0, 1, samples, endpoint=False)
    T = np.stack([t ** 3, t ** 2, t, np.ones_like(t)], 1) @ M
    parts = [T @ cv[k: k + 4] for k in range(len(cv) - 3)]
    end = np.array([[1.0, 1.0, 1.0, 1.0]]) @ M @ cv[-4:]
    return np.concatenate(parts + [end])


def _nurbs(cv: np.ndarray, weights: np.ndarray, knots: np.ndarray, order: int, samples: int = 2000) -> np.ndarray:
    """A NURBS curve by de Boor's algorithm in homogeneous coordinates, over its valid range."""
    p = order - 1
    if len(knots) != len(cv) + order:
        raise ValueError(f"a NURBS curve of order {order} and {len(cv)} points needs {len(cv) + order} knots, got {len(knots)}")
    h = np.column_stack([cv * weights[:, None], weights])
    lo, hi = knots[p], knots[len(cv)]
    out = []
    for u in np.linspace(lo, hi, samples):
        k = int(np.clip(np.searchsorted(knots, u, side="right") - 1, p, len(cv) - 1))
        d = h[k - p: k + 1].copy()
        for r in range(1, p + 1):
            for j in range(p, r - 1, -1):
                i = j + k - p
                denom = knots[i + p - r + 1] - knots[i]
                a = 0.0 if denom == 0 else (u - knots[i]) / denom
                d[j] = (1 - a) * d[j - 1] + a * d[j]
        out.append(d[p, :3] / d[p, 3])
    return np.array(out)


def _resample(points: np.ndarray, spacing: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, arc[-1], max(int(np.ceil(arc[-1] / spacing)) + 1, 2))
    return np.stack([np.interp(s, arc, points[:, k]) for k in range(3)], 1)


def _distances(a: np.ndarray, b: np.ndarray, window: int) -> np.ndarray:
    """For each point of ``a`` (both curves sampled evenly by arc length, in the same direction),
    its distance to the nearest point of ``b`` within ``window`` samples of the same arc fraction
    (a point further than that is over-estimated, never under-)."""
    out = np.empty(len(a))
    scale = (len(b) - 1) / max(len(a) - 1, 1)
    for start in range(0, len(a), 2048):
        idx = np.arange(start, min(start + 2048, len(a)))
        centre = np.rint(idx * scale).astype(int)
        lo = np.clip(centre - window, 0, len(b) - 1)
        span = np.minimum(np.arange(2 * window + 1)[None, :] + lo[:, None], len(b) - 1)
        r = b[span] - a[idx][:, None, :]
        out[idx] = np.sqrt(np.einsum("ijk,ijk->ij", r, r).min(1))
    return out


def _hausdorff(source: np.ndarray, points: np.ndarray, window: int) -> tuple[float, np.ndarray]:
    path = WindPath(points, "catmull-rom")
    fit = path.position(np.linspace(0, path.length, len(source)))
    to_fit = _distances(source, fit, window)
    return float(max(to_fit.max(), _distances(fit, source, window).max())), to_fit


def fit_catmull_rom(dense: np.ndarray, tolerance: float = TOLERANCE) -> tuple[np.ndarray, float]:
    """Control points on the curve ``dense`` (n,3) whose centripetal Catmull-Rom spline stays
    within ``tolerance`` of it (both ways: the Hausdorff distance of the two, sampled every DENSE
    m); returns (points, that distance). Greedy: a point is added where the spline is furthest
    from the curve until it is close enough."""
    source = _resample(dense, DENSE)
    n = len(source)
    chosen = sorted(set(np.linspace(0, n - 1, max(2, int(np.ceil((n - 1) * DENSE / 10.0)) + 1)).astype(int).tolist()))
    while True:
        worst, to_fit = _hausdorff(source, source[chosen], window=60)  # within 60 cm: quick, never optimistic
        if worst <= tolerance or len(chosen) >= MAX_POINTS:
            break
        to_fit[chosen] = -1.0  # the spline passes through its points: the next one where it is furthest
        chosen = sorted(set(chosen) | {int(np.argmax(to_fit))})
    return source[chosen], _hausdorff(source, source[chosen], window=400)[0]


def _stage_frame(stage, origin: str):
    from pxr import UsdGeom
    if not UsdGeom.StageHasAuthoredMetersPerUnit(stage):
        raise SceneError(f"{origin}: the stage does not author metersPerUnit: USD then reads it as centimetres "
                         "(0.01), which would make the road a hundredth of its size; export with units set "
                         "(Blender: scene unit scale; Maya: metersPerUnit 0.01 for cm)")
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    up = UsdGeom.GetStageUpAxis(stage)
    return mpu, up


def read_curve(path, prim_path: str = "", origin: str | None = None) -> ImportedCurve:
    """The wind path of one USD curve (see the module's docstring); SceneError naming the file,
    the prim and the problem otherwise."""
    from pxr import Usd, UsdGeom
    path = Path(path)
    origin = origin or str(path)
    if not path.is_file():
        raise SceneError(f"{origin}: curve file {path} not found")
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr.Tf.ErrorException: USD raises on a file it cannot read
        raise SceneError(f"{origin}: {path}: not a USD file USD can open ({str(exc).strip().splitlines()[-1]})") from None
    if stage is None:
        raise SceneError(f"{origin}: {path}: not a USD file USD can open")
    mpu, up = _stage_frame(stage, f"{origin}: {path}")
    curves = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves) or p.IsA(UsdGeom.NurbsCurves)]
    if prim_path:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim or not (prim.IsA(UsdGeom.BasisCurves) or prim.IsA(UsdGeom.NurbsCurves)):
            raise SceneError(f"{origin}: {path}: no BasisCurves or NurbsCurves prim at {prim_path}; curves there: "
                             + (", ".join(str(c.GetPath()) for c in curves) or "none"))
    else:
        if not curves:
            raise SceneError(f"{origin}: {path}: holds no BasisCurves or NurbsCurves prim")
        if len(curves) > 1:
            raise SceneError(f"{origin}: {path}: holds {len(curves)} curves ({', '.join(str(c.GetPath()) for c in curves)}); "
                             "say which with wind.prim")
        prim = curves[0]
    where = f"{origin}: {path}:{prim.GetPath()}"
    curve = UsdGeom.Curves(prim)
    points_attr = curve.GetPointsAttr()
    if points_attr.GetNumTimeSamples() > 1 or UsdGeom.Xformable(prim).TransformMightBeTimeVarying():
        warnings.warn(f"{where}: the curve is animated; its first time is read (a wind path does not move)", stacklevel=2)
    animated = points_attr.GetNumTimeSamples() > 0 or UsdGeom.Xformable(prim).TransformMightBeTimeVarying()
    time = Usd.TimeCode.EarliestTime() if animated else Usd.TimeCode.Default()
    authored = points_attr.Get(time)
    if authored is None:
        raise SceneError(f"{where}: has no points")
    cv = np.array(authored, np.float64).reshape(-1, 3)
    counts = list(curve.GetCurveVertexCountsAttr().Get(time) or [len(cv)])
    if len(counts) != 1:
        raise SceneError(f"{where}: holds {len(counts)} curves in one prim; a wind path is one curve (split them)")
    if len(cv) < 2:
        raise SceneError(f"{where}: needs at least 2 points, got {len(cv)}")
    if prim.IsA(UsdGeom.BasisCurves):
        bc = UsdGeom.BasisCurves(prim)
        ctype, basis, wrap = bc.GetTypeAttr().Get(), bc.GetBasisAttr().Get(), bc.GetWrapAttr().Get()
        if wrap == "periodic":
            raise SceneError(f"{where}: a closed (periodic) curve: a wind road runs from its start to its end")
        if ctype == "linear":
            dense, kind, label = cv, "linear", "BasisCurves linear"
        elif basis == "bezier":
            try:
                dense, kind, label = _bezier(cv), "catmull-rom", "BasisCurves cubic bezier"
            except ValueError as exc:
                raise SceneError(f"{where}: {exc}") from None
        elif basis in ("bspline", "catmullRom"):
            if wrap == "pinned":  # phantom end points, so that the curve starts and ends at the first and last
                cv = np.concatenate([[2 * cv[0] - cv[1]], cv, [2 * cv[-1] - cv[-2]]])
            if len(cv) < 4:
                raise SceneError(f"{where}: a cubic {basis} curve needs at least 4 points, got {len(cv)}")
            dense, kind, label = _uniform(cv, basis), "catmull-rom", f"BasisCurves cubic {basis} {wrap}"
        else:
            raise SceneError(f"{where}: basis {basis!r} is not read (linear, bezier, bspline, catmullRom are)")
    else:
        nc = UsdGeom.NurbsCurves(prim)
        order = int((nc.GetOrderAttr().Get(time) or [4])[0])
        knots = np.array(nc.GetKnotsAttr().Get(time) or [], np.float64)
        weights_attr = nc.GetPointWeightsAttr()
        weights = np.array(weights_attr.Get(time), np.float64) if weights_attr.HasAuthoredValue() else np.ones(len(cv))
        if len(weights) != len(cv):
            raise SceneError(f"{where}: {len(weights)} point weights for {len(cv)} points")
        try:
            dense = _nurbs(cv, weights, knots, order)
        except ValueError as exc:
            raise SceneError(f"{where}: {exc}") from None
        kind, label = "catmull-rom", f"NurbsCurves order {order}"
    matrix = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time), np.float64)
    dense = (np.column_stack([dense, np.ones(len(dense))]) @ matrix)[:, :3] * mpu
    if up == "Z":
        dense = np.column_stack([dense[:, 0], dense[:, 2], -dense[:, 1]])
    if kind == "linear":
        return ImportedCurve(dense, "linear", 0.0, str(prim.GetPath()), label)
    points, deviation = fit_catmull_rom(dense)
    if deviation > TOLERANCE:
        raise SceneError(f"{where}: our spline stays {100 * deviation:.1f} cm from the drawn curve with {len(points)} points "
                         f"(the limit is {100 * TOLERANCE:g} cm): simplify the curve")
    return ImportedCurve(points, kind, deviation, str(prim.GetPath()), label)
