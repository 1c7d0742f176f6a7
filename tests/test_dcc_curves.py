"""Wind paths from a DCC: USD curves read into our spline within 2 cm, with the stage's units, up
axis and the prim's transform; the refusals and the warning; the scene hash follows the points;
`clsway layout` writes what a DCC draws over. The Blender fixtures (tests/fixtures/dcc/) were
written by Blender 5.0.1's USD exporter (bench/dcc_curves.py draw)."""
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway.errors import SceneError
from clsway.path import WindPath
from clsway.usd_curves import TOLERANCE, read_curve

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = Path(__file__).resolve().parent / "fixtures" / "dcc"
DRAWN = np.array([(-30.0, 0.0, 6.0), (-10.0, 1.5, 7.0), (10.0, -1.5, 6.5), (30.0, 0.0, 6.0)])  # Blender, Z up


def z_up_to_y_up(p):
    p = np.asarray(p, np.float64)
    return np.column_stack([p[:, 0], p[:, 2], -p[:, 1]])


def hausdorff(a, b):
    """Both ways, in chunks (the curves are sampled every few mm)."""
    def one_way(x, y):
        return max(np.linalg.norm(x[i:i + 500, None, :] - y[None, :, :], axis=2).min(1).max() for i in range(0, len(x), 500))
    return max(one_way(a, b), one_way(b, a))


def ours(curve, n=6000):
    path = WindPath(curve.points, curve.kind)
    return path.position(np.linspace(0, path.length, n))


def de_casteljau(cv, n=3000):
    """Blender's Bezier from its USD points [P0, R0, L1, P1, ...], independently of clsway's
    reader (repeated linear interpolation), every few mm along each segment."""
    t = np.linspace(0, 1, n)[:, None]
    out = []
    for k in range(0, len(cv) - 1, 3):
        q = [np.asarray(p, float)[None, :] for p in cv[k:k + 4]]
        while len(q) > 1:
            q = [(1 - t) * a + t * b for a, b in zip(q, q[1:])]
        out.append(q[0])
    return np.concatenate(out)


def test_blenders_bezier_poly_and_nurbs_read_within_2_cm():
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(str(FIXTURES / "road_bezier.usda"))
    cv = np.array(UsdGeom.BasisCurves(stage.GetPrimAtPath("/root/road_bezier/road_bezier")).GetPointsAttr().Get())
    bezier = read_curve(FIXTURES / "road_bezier.usda")
    assert bezier.kind == "catmull-rom" and bezier.prim == "/root/road_bezier/road_bezier"
    assert hausdorff(ours(bezier), z_up_to_y_up(de_casteljau(cv))) < TOLERANCE + 2e-3
    assert bezier.deviation <= TOLERANCE
    poly = read_curve(FIXTURES / "road_poly.usda")
    assert poly.kind == "linear"
    np.testing.assert_allclose(poly.points, z_up_to_y_up(DRAWN), atol=1e-5)
    nurbs = read_curve(FIXTURES / "road_nurbs.usda")
    # Blender's order-4 NURBS with endpoint knots over 4 points is the cubic Bezier of those points
    assert hausdorff(ours(nurbs), z_up_to_y_up(de_casteljau(DRAWN))) < TOLERANCE + 2e-3
    for curve in (bezier, nurbs):  # the road starts and ends where it was drawn
        np.testing.assert_allclose(curve.points[[0, -1]], z_up_to_y_up(DRAWN[[0, -1]]), atol=1e-3)


def write_curve(path: Path, points, basis="catmullRom", wrap="pinned", kind="cubic", mpu=1.0, up="Y", translate=None,
                curves=1, animated=False, counts=None):
    from pxr import Gf, Usd, UsdGeom, Vt
    stage = Usd.Stage.CreateNew(str(path))
    if mpu is not None:
        UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    for c in range(curves):
        parent = UsdGeom.Xform.Define(stage, f"/root/road{c}")
        if translate is not None:
            parent.AddTranslateOp().Set(Gf.Vec3d(*translate))
        curve = UsdGeom.BasisCurves.Define(stage, f"/root/road{c}/curve")
        curve.CreateTypeAttr(kind)
        curve.CreateBasisAttr(basis)
        curve.CreateWrapAttr(wrap)
        pts = Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in points])
        if animated:
            curve.CreatePointsAttr().Set(pts, 1.0)
            curve.GetPointsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(p[0], p[1] + 1, p[2]) for p in pts]), 2.0)
        else:
            curve.CreatePointsAttr(pts)
        curve.CreateCurveVertexCountsAttr(counts or [len(points)])
    stage.GetRootLayer().Save()
    return path


def test_catmull_rom_and_bspline_in_centimetres_with_a_transform(tmp_path):
    """Maya writes centimetres; the prim's parent is moved: both applied, within 2 cm."""
    cv = np.array([[-2000.0, 600, 0], [-1000, 700, 300], [0, 650, -200], [1000, 600, 100], [2000, 600, 0]])  # cm
    for basis in ("catmullRom", "bspline"):
        path = write_curve(tmp_path / f"{basis}.usda", cv, basis=basis, mpu=0.01, translate=(100.0, 0.0, 500.0))
        curve = read_curve(path)
        assert curve.deviation <= TOLERANCE
        start = (cv[0] + [100.0, 0, 500.0]) * 0.01  # pinned: the curve starts at the first point, in metres
        np.testing.assert_allclose(curve.points[0], start, atol=1e-3)
        np.testing.assert_allclose(curve.points[-1], (cv[-1] + [100.0, 0, 500.0]) * 0.01, atol=1e-3)


def test_unauthored_units_closed_several_and_animated_curves(tmp_path):
    cv = [[0, 6, 0], [10, 6, 2], [20, 6, 0], [30, 6, 1]]
    with pytest.raises(SceneError, match="metersPerUnit"):
        read_curve(write_curve(tmp_path / "units.usda", cv, mpu=None))
    with pytest.raises(SceneError, match="closed"):
        read_curve(write_curve(tmp_path / "closed.usda", cv, wrap="periodic"))
    several = write_curve(tmp_path / "several.usda", cv, curves=2)
    with pytest.raises(SceneError, match="/root/road0/curve.*/root/road1/curve.*wind.prim"):
        read_curve(several)
    assert read_curve(several, "/root/road1/curve").prim == "/root/road1/curve"
    with pytest.raises(SceneError, match="no BasisCurves"):
        read_curve(several, "/root/nothing")
    with pytest.raises(SceneError, match="2 curves in one prim"):
        read_curve(write_curve(tmp_path / "two.usda", cv + cv, counts=[4, 4]))
    with pytest.warns(UserWarning, match="animated"):
        curve = read_curve(write_curve(tmp_path / "animated.usda", cv, animated=True))
    assert curve.points[0][1] == pytest.approx(6.0, abs=1e-3)  # its first time
    with pytest.raises(SceneError, match=r"/root/road0/curve: a cubic bezier curve needs 3n \+ 1 points, got 5"):
        read_curve(write_curve(tmp_path / "bezier5.usda", cv + [[40, 6, 0]], basis="bezier", wrap="nonperiodic"))
    broken = tmp_path / "broken.usda"
    broken.write_text("#usda 1.0\n(\n  this is not usd\n")
    with pytest.raises(SceneError, match="broken.usda: not a USD file"):
        read_curve(broken)


def test_a_scene_takes_its_path_from_a_curve_and_hashes_the_points(tmp_path):
    text = (ROOT / "scenes" / "wind_corridor.toml").read_text()
    start = text.index("points = [[")
    end = text.index("\n", start)
    for name in ("road.usda", "other_name.usda"):
        shutil.copy(FIXTURES / "road_bezier.usda", tmp_path / name)
    first, second = tmp_path / "a.toml", tmp_path / "b.toml"
    first.write_text(text[:start] + 'curve = "road.usda"' + text[end:])
    second.write_text(text[:start] + 'curve = "other_name.usda"' + text[end:])
    a, b = clsway.load_scene(first), clsway.load_scene(second)
    assert len(a.wind[0].points) > 4 and a.wind[0].kind == "catmull-rom"
    assert a.hash() == b.hash()  # the same points under another file name: the same cache
    shutil.copy(FIXTURES / "road_nurbs.usda", tmp_path / "other_name.usda")
    assert clsway.load_scene(second).hash() != a.hash()  # the curve edited: simulated again
    both = tmp_path / "both.toml"
    both.write_text(text[:end] + '\ncurve = "road.usda"' + text[end:])
    with pytest.raises(SceneError, match=r"wind\[0\]: points and curve"):
        clsway.load_scene(both)
    missing = tmp_path / "missing.toml"
    missing.write_text(text[:start] + 'curve = "nowhere.usda"' + text[end:])
    with pytest.raises(SceneError, match=r"wind\[0\].curve: .*not found"):
        clsway.load_scene(missing)


def test_the_layout_holds_the_forest_the_camera_and_the_wind(tmp_path):
    from pxr import Usd, UsdGeom
    from clsway.usd import export_layout
    out = tmp_path / "layout.usda"
    scene = clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml")
    scene.camera.keys = [clsway.scene.CameraKey(frame=1, position=(0.0, 12.0, 40.0), target=(0.0, 6.0, 0.0), fov=50.0)]
    done = export_layout(scene.validate(), out)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.StageHasAuthoredMetersPerUnit(stage) and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    crowns = [p for p in stage.Traverse() if p.GetName() == "crown"]
    trunks = [p for p in stage.Traverse() if p.GetName() == "trunk"]
    assert done["trees"] == len(crowns) == len(trunks) == 12
    assert stage.GetPrimAtPath("/layout/camera").IsA(UsdGeom.Camera)
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath("/layout/wind_0"))
    pts = np.array(curve.GetPointsAttr().Get())
    np.testing.assert_allclose(pts[[0, -1]], np.array(scene.wind[0].points, float)[[0, -1]], atol=1e-3)
