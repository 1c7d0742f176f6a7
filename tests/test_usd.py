"""USD export, read back by usd-core itself (not by our writer): the points of every tree at every
frame are the cache's, velocities are central differences in m/s, the stage's units and rates
are what DCCs need, ranges exported apart stitch, USD's validators find nothing, and bad
requests are clear errors that leave earlier output alone."""
import json

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402
from click.testing import CliRunner  # noqa: E402

import clsway  # noqa: E402
from clsway.cli import main  # noqa: E402
from clsway.render.foliage import Foliage  # noqa: E402
from clsway.scene import CameraKey, CameraSpec, RenderSpec, WindSpec, WindStageSpec  # noqa: E402
from clsway.errors import UsdError  # noqa: E402
from clsway.usd import export_usd, tree_name  # noqa: E402

FPS = 24.0


def usd_scene():
    wind = WindSpec(points=[(-10, 4, 0), (10, 4, 0)], kind="linear", stages=[WindStageSpec(births=60, cone=4.0, lifetime=4.0)])
    return clsway.Scene(
        scene=clsway.SceneInfo(name="usd", seed=5),
        time=clsway.TimeSpec(fps=FPS, preroll=0.05, settle=0.0, wind_in=0.0, frames="1-4"),
        trees=[clsway.TreeSpec(preset="conifer")], forest=clsway.ForestSpec(count=2, positions=[(0, 0), (3, 1)]),
        wind=[wind], render=RenderSpec(resolution=(64, 36), leaf_copies=2),
        camera=CameraSpec(keys=[CameraKey(frame=1, position=(0, 3, 20), target=(0, 3, 0), fov=40.0),
                                       CameraKey(frame=4, position=(4, 3, 20), target=(4, 3, 0), fov=30.0)])).validate()


@pytest.fixture(scope="module")
def cached(tmp_path_factory):
    folder = tmp_path_factory.mktemp("usd")
    scene = usd_scene()
    cache = clsway.simulate(scene, folder / "cache", progress=False, checkpoint_minutes=0)
    return scene, cache, folder


@pytest.fixture(scope="module")
def exported(cached):
    scene, cache, folder = cached
    out = folder / "a" / "forest.usd"
    stats = export_usd(scene, cache, out, velocities=True, progress=False)
    return scene, cache, out, stats


def _tree_points(cache, f, tree, part):
    frame = cache.frame(f)
    top = cache.topology
    if part == "leaves":
        return frame.leaf_positions[top.leaf_vertex_tree == tree]
    return frame.branch_positions[top.branch_vertex_tree == tree]


def test_the_stage_reads_back_with_every_trees_points_at_every_frame(exported):
    scene, cache, out, stats = exported
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == FPS == stage.GetFramesPerSecond()
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    assert stage.GetDefaultPrim().GetPath() == "/forest"
    assert stats.frames == [1, 2, 3, 4]
    for tree in range(2):
        prim = stage.GetPrimAtPath(f"/forest/{tree_name(tree)}")
        assert Usd.ModelAPI(prim).GetKind() == "component"
        for part in ("bark", "leaves"):
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/forest/{tree_name(tree)}/{part}"))
            assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
            counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
            indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
            api = UsdGeom.PrimvarsAPI(mesh)
            rest = np.array(api.GetPrimvar("rest").Get())
            assert api.GetPrimvar("tree_id").Get() == tree
            st = np.array(api.GetPrimvar("st").Get())
            assert len(st) == len(rest) and np.isfinite(st).all()
            if part == "leaves":  # petiole (v 0) to tip (v 1), across 0..1 with the midrib at 0.5
                assert st.min() >= 0 and st.max() <= 1 and st[:, 1].max() == 1.0 and st[:, 1].min() < 0.05
            else:  # around the trunk 0..1, up it in metres
                assert 0 <= st[:, 0].min() and st[:, 0].max() <= 1 and st[:, 1].max() > 5.0
            assert (counts == 3).all() and indices.max() < len(rest) and len(indices) == 3 * len(counts)
            for f in (1, 2, 3, 4):
                points = np.array(mesh.GetPointsAttr().Get(f))
                # the cache's decoded float32, bit for bit: its int16 quantisation does not leak further
                np.testing.assert_array_equal(points, _tree_points(cache, f, tree, part))
                extent = np.array(mesh.GetExtentAttr().Get(f))
                np.testing.assert_array_equal(extent, [points.min(0), points.max(0)])
            # velocities: m/s, central differences at frame 2, one-sided at the cache's end
            v2 = np.array(mesh.GetVelocitiesAttr().Get(2))
            want = (_tree_points(cache, 3, tree, part).astype(np.float64) - _tree_points(cache, 1, tree, part)) * FPS / 2
            np.testing.assert_allclose(v2, want, rtol=1e-5, atol=1e-6)
            v4 = np.array(mesh.GetVelocitiesAttr().Get(4))
            want = (_tree_points(cache, 4, tree, part).astype(np.float64) - _tree_points(cache, 3, tree, part)) * FPS
            np.testing.assert_allclose(v4, want, rtol=1e-5, atol=1e-6)
            assert np.abs(v2).max() > 1e-4  # the trees move
    # the whole forest's vertices are there, once each
    top = cache.topology
    assert stats.vertices == len(top.leaf_rest_positions) + len(top.branch_rest_positions)


def test_the_wind_matte_camera_and_wind_path_come_along(exported):
    scene, cache, out, _ = exported
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/forest/{tree_name(0)}/leaves"))
    matte = np.array(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("wind_matte").Get(3))
    frame, top = cache.frame(3), cache.topology
    np.testing.assert_array_equal(matte, frame.particle_wind_force[top.leaf_vertex_particle][top.leaf_vertex_tree == 0])
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath("/forest/wind_0"))
    points = np.array(curve.GetPointsAttr().Get())
    assert curve.GetTypeAttr().Get() == "linear" and len(points) > 40
    np.testing.assert_allclose(points[[0, -1]], [(-10, 4, 0), (10, 4, 0)], atol=1e-5)
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/forest/camera"))
    for f, eye, fov in ((1, (0, 3, 20), 40.0), (4, (4, 3, 20), 30.0)):
        gf = camera.GetCamera(f)
        m = np.array(gf.transform)  # row vectors: the translation is the last row
        np.testing.assert_allclose(m[3, :3], eye, atol=1e-5)
        np.testing.assert_allclose(-m[2, :3], [0, 0, -1], atol=1e-6)  # looks down -Z of its frame: towards the target
        horizontal = 2 * np.degrees(np.arctan(0.5 * gf.horizontalAperture / gf.focalLength))
        assert abs(horizontal - fov) < 1e-4


def _validation_errors(stage):
    """Every error USD's validation framework (what `usdchecker` runs; usd-core 26 dropped the
    Python ComplianceChecker) reports on the stage, with all its validators loaded."""
    from pxr import UsdValidation
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 20  # the geometry, shading and asset validators, not an empty suite
    return [f"{e.GetName()}: {e.GetMessage()}" for e in UsdValidation.ValidationContext(validators).Validate(stage)]


def test_usd_validation_reports_nothing(exported):
    _, _, out, _ = exported
    assert _validation_errors(Usd.Stage.Open(str(out))) == []
    # and it would: a stage without the units and up axis DCCs need is reported
    bare = Usd.Stage.CreateInMemory()
    UsdGeom.Mesh.Define(bare, "/forest")
    bare.SetDefaultPrim(bare.GetPrimAtPath("/forest"))
    assert any(e.startswith("MissingMetersPerUnitMetadata") for e in _validation_errors(bare))


def test_ranges_exported_apart_stitch_into_one_cache(cached, exported):
    """Frames 1-2 and 3-4 exported by two calls (two farm machines) into one output give the
    stage of one export; the second call leaves the top layer untouched."""
    scene, cache, folder = cached
    _, _, whole, _ = exported
    out = folder / "split" / "forest.usd"
    export_usd(scene, cache, out, frames="1-2", velocities=True, progress=False)
    top = out.read_bytes()
    stage = Usd.Stage.Open(str(out))
    leaves = f"/forest/{tree_name(1)}/leaves"
    held = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(leaves)).GetPointsAttr().Get(4))
    np.testing.assert_array_equal(held, _tree_points(cache, 2, 1, "leaves"))  # not exported yet: USD holds frame 2
    export_usd(scene, cache, out, frames="3-4", velocities=True, progress=False)
    assert out.read_bytes() == top
    a, b = Usd.Stage.Open(str(out)), Usd.Stage.Open(str(whole))
    for f in (1, 2, 3, 4):
        pa = np.array(UsdGeom.Mesh(a.GetPrimAtPath(leaves)).GetPointsAttr().Get(f))
        pb = np.array(UsdGeom.Mesh(b.GetPrimAtPath(leaves)).GetPointsAttr().Get(f))
        np.testing.assert_array_equal(pa, pb)


def test_rendered_leaves_are_the_renderers_copies(cached):
    scene, cache, folder = cached
    out = folder / "rendered" / "forest.usdc"
    stats = export_usd(scene, cache, out, frames="2", leaves="rendered", progress=False)
    foliage = Foliage.for_scene(scene, cache.topology)
    assert foliage.copies == 2 and foliage.size.min() > 1  # the scene's keys, and the drawn leaves grown
    drawn = foliage.positions(cache.frame(2).leaf_positions)
    tree = foliage.replicate(cache.topology.leaf_vertex_tree)
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/forest/{tree_name(0)}/leaves"))
    np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get(2)), drawn[tree == 0])
    assert not mesh.GetVelocitiesAttr().HasAuthoredValue()
    assert len(np.array(mesh.GetFaceVertexCountsAttr().Get())) == 2 * (cache.topology.leaf_vertex_tree[
        cache.topology.leaf_triangles[:, 0]] == 0).sum()
    assert stats.vertices == 2 * len(cache.topology.leaf_rest_positions) + len(cache.topology.branch_rest_positions)


def test_bad_requests_are_clear_errors_and_leave_earlier_output(cached, exported, tmp_path):
    scene, cache, folder = cached
    _, _, out, _ = exported
    before = out.read_bytes()
    with pytest.raises(UsdError, match="another export"):
        export_usd(scene, cache, out, leaves="rendered", velocities=True, progress=False)
    assert out.read_bytes() == before
    with pytest.raises(UsdError, match="another export"):
        export_usd(scene, cache, out, progress=False)  # the same, without velocities: another export too
    with pytest.raises(clsway.CacheError, match="not in the cache"):
        export_usd(scene, cache, tmp_path / "x.usd", frames="5", progress=False)
    runner = CliRunner()
    bad = runner.invoke(main, ["usd", str(tmp_path / "none.toml"), "--cache", str(folder / "cache"), "--leaves", "all"])
    assert bad.exit_code == 2 and "--leaves" in bad.output
    with pytest.raises(UsdError, match=r"f\.abc: the output must end in \.usd"):
        export_usd(scene, cache, tmp_path / "f.abc", progress=False)


CLI_SCENE = """
[scene]
name = "usd_cli"
[time]
frames = "1-2"
preroll = 0.0
settle = 0.0
[trees]
preset = "conifer"
"""


def test_the_cli_exports_and_reports_sizes(tmp_path):
    toml = tmp_path / "usd_cli.toml"
    toml.write_text(CLI_SCENE)
    clsway.simulate(clsway.load_scene(toml), tmp_path / "c", progress=False, checkpoint_minutes=0)
    out = tmp_path / "f.usd"
    result = CliRunner().invoke(main, ["usd", str(toml), "--cache", str(tmp_path / "c"), "-o", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath(f"/forest/{tree_name(0)}/leaves") and (tmp_path / "f.clips" / "frame.0002.usdc").is_file()
    missing = CliRunner().invoke(main, ["usd", str(toml), "--cache", str(tmp_path / "none"), "-o", str(tmp_path / "g.usd")])
    assert missing.exit_code != 0 and "clsway: error" in missing.output and not (tmp_path / "g.usd").exists()


def test_an_export_that_would_not_fit_on_the_disk_is_refused_first(cached, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple
    scene, cache, _ = cached
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10 ** 9, 10 ** 9, 1000))
    with pytest.raises(UsdError, match=r"4 frames of [\d,]+ vertices need about .* GB.*free"):
        export_usd(scene, cache, tmp_path / "u" / "f.usd", progress=False)
    assert not (tmp_path / "u").exists() or not any((tmp_path / "u").rglob("*"))
