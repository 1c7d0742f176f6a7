"""Rendering: EXRs read back by an independent reader with the channels, size and
metadata promised; farm behaviour (atomic frames, --skip-existing, split ranges); camera and
foliage geometry; previews."""
import math
import os
from pathlib import Path

import numpy as np
import pytest

import clsway
import clsway.render
from clsway.render import frame_path, frame_seed, render_sequence
from clsway.camera import CameraPose, pose_at
from clsway.render.camera import project
from clsway.render.foliage import Foliage
from clsway.scene import CameraKey, CameraSpec, RenderSpec, WindSpec, WindStageSpec

import exr_reader

W, H = 64, 36
CHANNELS = sorted(["R", "G", "B", "A", "Z", "N.X", "N.Y", "N.Z", "albedo.R", "albedo.G", "albedo.B", "tree.id", "wind.matte",
                   "forward.u", "forward.v", "backward.u", "backward.v",
                   *(f"{layer}{k:02d}.{c}" for layer in ("CryptoObject", "CryptoMaterial", "CryptoAsset")
                     for k in range(3) for c in "RGBA"), "sky.R", "sky.G", "sky.B", "ground.matte", "ground.shadow"])


def tiny_scene():
    wind = WindSpec(points=[(-10, 5, 0), (10, 5, 0)], kind="linear",
                    stages=[WindStageSpec(births=60, cone=4.0, lifetime=4.0)])
    return clsway.Scene(scene=clsway.SceneInfo(name="tiny", seed=3), time=clsway.TimeSpec(preroll=0.05, settle=0.0, wind_in=0.0, frames="1-2"),
                        trees=[clsway.TreeSpec(preset="conifer")], wind=[wind],
                        render=RenderSpec(resolution=(W, H), spp=2, aov_spp=2, leaf_copies=2, ground_variation=0.0)).validate()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("render")
    scene = tiny_scene()
    cache = clsway.simulate(scene, folder / "cache", progress=False)
    lines = []
    stats = render_sequence(scene, cache, str(folder / "exr" / "tiny.####.exr"), progress=False, log=lines.append)
    return scene, folder, cache, stats, lines


def test_exrs_open_in_an_independent_reader(rendered):
    scene, folder, cache, stats, _ = rendered
    for f in (1, 2):
        path = folder / "exr" / f"tiny.{f:04d}.exr"
        header, channels = exr_reader.read(path)
        assert sorted(channels) == CHANNELS
        assert header["dataWindow"] == (0, 0, W - 1, H - 1)
        assert header["compression"] == 3  # ZIP
        kinds = dict(header["channels"])
        assert kinds["R"] == 1 and kinds["A"] == 1 and kinds["N.X"] == 1  # half by default
        assert kinds["Z"] == 2 and kinds["tree.id"] == 2  # depth and IDs stay float
        assert header["clsway/frame"] == f and header["clsway/spp"] == 2
        assert header["clsway/seed"] == frame_seed(3, 0)  # a camera that never moves keeps one seed (seed_mode "camera")
        assert header["clsway/scene_hash"] == scene.hash() == cache.scene_hash
        assert header["software"].startswith(f"clsway {clsway.__version__} (Mitsuba 3.9.1")
        assert header["worldToCamera"].shape == (4, 4) and header["worldToNDC"].shape == (4, 4)
        kind, xy = header["chromaticities"]  # scene-linear Rec.709, D65
        assert kind == "chromaticities" and np.allclose(xy, [0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290])
        assert header["clsway/exposure_metered"] == 1 and -10 < header["clsway/exposure"] < 20
        a = channels["A"].astype(float)
        assert 0 <= a.min() and a.max() <= 1 and a.max() == 1.0  # the tree and ground cover some pixels
        ids = channels["tree.id"]
        assert set(np.unique(ids)) <= {0.0, 1.0} and (ids == 1).sum() > 20  # whole numbers: one tree
        z = channels["Z"]
        seen = a > 0.99
        ground_or_tree = z[seen][z[seen] != clsway.render.BACKGROUND_Z]  # (the horizon's pixels may miss in the AOV pass)
        assert len(ground_or_tree) > 0.98 * seen.sum()
        assert np.all(ground_or_tree > 1) and np.all(ground_or_tree < 3500)  # metres, in front of the camera (ground: +-2 km)
        n = np.stack([channels[f"N.{c}"].astype(float) for c in "XYZ"], -1)
        hit = seen & (z != clsway.render.BACKGROUND_Z)
        assert np.allclose(np.linalg.norm(n[hit], axis=-1), 1, atol=0.02)
        matte = channels["wind.matte"].astype(float)
        assert cache.frame(f).stats["wind_hit_particles"] > 0
        # the wind shows, and never on pixels that saw only ground (their albedo is the ground's;
        # tree.id is not the test: its one sample misses twigs the AOV pass's two samples hit)
        ground = np.all([np.abs(channels[f"albedo.{c}"].astype(float) - g) < 2e-3
                         for c, g in zip("RGB", scene.render.ground_color)], axis=0)
        assert ground.sum() > 100 and 0 < matte.max() <= 1 and np.all(matte[ground] == 0)
        rgb = np.stack([channels[c].astype(float) for c in "RGB"], -1)
        assert np.isfinite(rgb).all() and rgb.max() > 0.01


def test_variant_is_logged_with_its_reason(rendered):
    _, _, _, stats, lines = rendered
    assert any(line.startswith(f"render: Mitsuba variant {stats.variant} (") for line in lines)
    assert stats.variant in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")


def test_the_tree_matte_is_where_the_camera_sees_the_tree(rendered):
    scene, folder, cache, _, _ = rendered
    header, channels = exr_reader.read(folder / "exr" / "tiny.0001.exr")
    from clsway.render.camera import project
    xy, front = project(cache.frame(1).branch_positions, header["worldToNDC"], W, H)
    inside = front & (xy[:, 0] >= 0) & (xy[:, 0] < W) & (xy[:, 1] >= 0) & (xy[:, 1] < H)
    assert inside.mean() > 0.95
    ids = channels["tree.id"]
    tree = np.pad(ids == 1, 1)
    near = np.zeros_like(ids, bool)  # a tree pixel in the 3x3 around (thin twigs cover parts of pixels)
    for dy in range(3):
        for dx in range(3):
            near |= tree[dy:dy + H, dx:dx + W]
    # thin twigs at 64x36 are partly missed by the one-sample ID pass: about 0.8 land on or next
    # to a tree pixel (0.76 to 0.80 measured); moved by a tenth of the width, the projection misses
    on = near[xy[inside, 1].astype(int), xy[inside, 0].astype(int)].mean()
    shifted = near[xy[inside, 1].astype(int), np.clip(xy[inside, 0] + W // 10, 0, W - 1).astype(int)].mean()
    assert on > 0.7 and on > 1.5 * shifted, (on, shifted)
    lo, hi = xy[inside].min(0), xy[inside].max(0)
    ys, xs = np.nonzero(ids == 1)
    assert lo[0] - 3 <= xs.min() and xs.max() <= hi[0] + 6 and lo[1] - 3 <= ys.min()


def test_each_frame_states_its_timings_by_part(rendered):
    from clsway.render.sequence import FRAME_PARTS
    _, _, _, stats, lines = rendered
    for f in stats.frames:
        assert set(FRAME_PARTS) <= set(f) and all(f[part] >= 0 for part in FRAME_PARTS)
        assert f["total"] >= f["beauty"] + f["bvh"] and f["crypto"] > 0 and f["vectors"] > 0
        assert any(line.startswith(f"render: frame {f['frame']}: ") and "bvh" in line for line in lines)
    assert 0 < stats.build_bvh_seconds <= stats.build_seconds


def test_a_moving_camera_places_each_frame_once_at_its_own_level_of_detail(rendered, tmp_path, monkeypatch):
    """With motion vectors a frame is drawn beside both neighbours; each is placed at its own
    camera's level of detail, so the placement a frame renders is the one its neighbours read."""
    import dataclasses
    scene, _, cache, _, _ = rendered
    moving = dataclasses.replace(scene, render=dataclasses.replace(scene.render, leaf_lod_pixels=2.0),
                                 camera=CameraSpec(keys=[CameraKey(frame=1, position=(0, 3, 14), target=(0, 3, 0), fov=40),
                                                         CameraKey(frame=2, position=(1, 3, 14), target=(1, 3, 0), fov=40)]))
    placed = []
    positions = Foliage.positions
    monkeypatch.setattr(Foliage, "positions", lambda self, *a, **k: placed.append(1) or positions(self, *a, **k))
    stats = render_sequence(moving, cache, str(tmp_path / "m.####.exr"), aovs=["vectors"], progress=False,
                            log=lambda _: None, timings=False)
    assert [f["frame"] for f in stats.frames] == [1, 2] and len(placed) == 1 + 2  # the rest pose at the build, each frame


def test_skip_existing_resumes_and_a_split_range_gives_the_same_frame(rendered):
    scene, folder, cache, _, _ = rendered
    out = str(folder / "exr" / "tiny.####.exr")
    first, second = folder / "exr" / "tiny.0001.exr", folder / "exr" / "tiny.0002.exr"
    before = first.stat().st_mtime_ns
    second.write_bytes(b"not an exr")  # as if a foreign tool broke it
    stats = render_sequence(scene, cache, out, skip_existing=True, progress=False, log=lambda _: None)
    assert [f["frame"] for f in stats.frames] == [2]
    assert first.stat().st_mtime_ns == before
    exr_reader.read(second)
    # frame 2 alone, in another folder: same seed, same pixels (Mitsuba reproduces to float rounding)
    alone = render_sequence(scene, cache, str(folder / "alone" / "tiny.####.exr"), frames=[2], progress=False,
                            log=lambda _: None)
    assert len(alone.frames) == 1
    _, a = exr_reader.read(second)
    _, b = exr_reader.read(folder / "alone" / "tiny.0002.exr")
    for c in "RGBA":
        np.testing.assert_allclose(a[c].astype(float), b[c].astype(float), atol=2e-3)
    assert np.array_equal(a["tree.id"], b["tree.id"])


def test_no_temporary_files_are_left(rendered):
    _, folder, _, _, _ = rendered
    assert not [p for p in (folder / "exr").iterdir() if p.name.startswith(".")]
    assert oct((folder / "exr" / "tiny.0001.exr").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_float_output_on_request(rendered, tmp_path):
    scene, _, cache, _, _ = rendered
    render_sequence(scene, cache, str(tmp_path / "f.####.exr"), frames=[1], half=False, aovs=["Z"], progress=False,
                    log=lambda _: None)
    header, channels = exr_reader.read(tmp_path / "f.0001.exr")
    assert sorted(channels) == ["A", "B", "G", "R", "Z"] and all(t == 2 for _, t in header["channels"])


def test_bad_render_input_is_refused(rendered, tmp_path):
    scene, _, cache, _, _ = rendered
    other = tiny_scene()
    other.scene.seed = 4
    with pytest.raises(clsway.CacheError, match="simulated from another scene"):
        render_sequence(other, cache, str(tmp_path / "x.####.exr"), progress=False, log=lambda _: None)
    with pytest.raises(clsway.CacheError, match=r"frames \[7\] are not in the cache"):
        render_sequence(scene, cache, str(tmp_path / "x.####.exr"), frames=[7], progress=False, log=lambda _: None)
    with pytest.raises(ValueError, match="needs one run of #"):
        render_sequence(scene, cache, str(tmp_path / "x.exr"), progress=False, log=lambda _: None)
    with pytest.raises(clsway.SceneError, match="unknown AOV 'depth'"):
        render_sequence(scene, cache, str(tmp_path / "x.####.exr"), aovs=["depth"], progress=False, log=lambda _: None)
    assert not list(tmp_path.iterdir())  # nothing written


def test_render_keys_do_not_change_the_cache_hash():
    a, b = tiny_scene(), tiny_scene()
    b.render.spp = 99
    b.camera.fov = 20
    assert a.hash() == b.hash() and a.hash(render=True) != b.hash(render=True)


def test_existing_frames_are_found_by_their_pattern(tmp_path):
    from clsway.render.exr import existing_frames
    for name in ("a.0001.exr", "a.0012.exr", "a.01.exr", "b.0003.exr", "a.0007.exr.tmp"):
        (tmp_path / name).write_bytes(b"")
    assert existing_frames(str(tmp_path / "a.####.exr")) == [1, 12]
    assert existing_frames(str(tmp_path / "a.%04d.exr")) == [1, 12]
    assert existing_frames(str(tmp_path / "none" / "a.####.exr")) == []


def test_frame_path_padding():
    assert str(frame_path("out/f.####.exr", 7)) == "out/f.0007.exr"
    assert str(frame_path("out/f.%05d.exr", 7)) == "out/f.00007.exr"
    assert str(frame_path("out/f.##.exr", 123)) == "out/f.123.exr"


def test_camera_keys_interpolate_and_hold():
    cam = CameraSpec(keys=[CameraKey(frame=1, position=(0, 2, 10), target=(0, 2, 0), fov=40),
                           CameraKey(frame=11, position=(10, 2, 10), target=(0, 4, 0), fov=20)])
    mid = pose_at(cam, 6, None, 16 / 9)
    np.testing.assert_allclose(mid.position, [5, 2, 10])
    np.testing.assert_allclose(mid.target, [0, 3, 0])
    assert mid.fov == pytest.approx(30)
    np.testing.assert_allclose(pose_at(cam, -5, None, 1).position, [0, 2, 10])
    np.testing.assert_allclose(pose_at(cam, 50, None, 1).position, [10, 2, 10])


def test_projection_puts_the_target_at_the_centre_and_keeps_the_fov():
    pose = CameraPose(np.array([3.0, 2, 10]), np.array([0.0, 1, 0]), 60.0)
    xy, front = project(np.array([[0.0, 1, 0]]), pose.world_to_ndc(200, 100), 200, 100)
    assert front[0] and np.allclose(xy[0], [100, 50])
    # a point on the edge of the horizontal field of view lands on the image's edge
    f = (pose.target - pose.position) / np.linalg.norm(pose.target - pose.position)
    right = np.cross(f, [0, 1, 0])
    right /= np.linalg.norm(right)
    edge = pose.position + 10 * f + 10 * math.tan(math.radians(30)) * right
    xy, _ = project(edge[None], pose.world_to_ndc(200, 100), 200, 100)
    assert xy[0, 0] == pytest.approx(200, abs=1e-6) and xy[0, 1] == pytest.approx(50, abs=1e-6)


def test_auto_camera_sees_the_whole_forest():
    pts = np.random.default_rng(0).uniform([-20, 0, -15], [20, 14, 15], (2000, 3))
    pose = pose_at(CameraSpec(), 1, pts, 16 / 9)
    xy, front = project(pts, pose.world_to_ndc(1600, 900), 1600, 900)
    assert front.all() and (xy[:, 0] >= 0).all() and (xy[:, 0] <= 1600).all()
    assert (xy[:, 1] >= 0).all() and (xy[:, 1] <= 900).all()
    assert xy[:, 0].max() - xy[:, 0].min() > 0.6 * 1600  # ... and fills the frame
    # the points touch the frame's edges on one axis (to FRAME_FILL) and are centred on the other (to 1%)
    from clsway.camera import FRAME_FILL
    for elevation in (6.0, 25.0):
        pose = pose_at(CameraSpec(elevation=elevation), 1, pts, 16 / 9)
        xy, front = project(pts, pose.world_to_ndc(1600, 900), 1600, 900)
        ndc = np.column_stack([xy[:, 0] / 800 - 1, 1 - xy[:, 1] / 450])
        assert front.all() and np.abs(ndc).max() <= FRAME_FILL + 1e-6
        span = ndc.max(0) - ndc.min(0)
        binding = int(np.argmin(np.abs(span - 2 * FRAME_FILL)))
        assert span[binding] == pytest.approx(2 * FRAME_FILL, abs=1e-3)
        assert ndc[:, 1 - binding].max() + ndc[:, 1 - binding].min() == pytest.approx(0, abs=0.02)


def test_leaf_copies_ride_with_their_leaf(conifer):
    """Move every leaf rigidly: each copy moves by the same rigid motion (the copies are carried
    by the leaf's own frame), and copy 0 is the simulated leaf itself."""
    class Top:
        leaf_vertex_leaf = conifer.leaf_vertex_leaf
        leaf_rest_positions = conifer.leaf_vertex_rest
        leaf_vertex_petiole = conifer.leaf_vertex_petiole
    fol = Foliage(Top, copies=4, spread=0.2, seed=1)
    rest = conifer.leaf_vertex_rest.astype(np.float64)
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    moved = rest @ R.T + [1.0, 2.0, 3.0]
    a = fol.positions(rest.astype(np.float32)).astype(np.float64)
    b = fol.positions(moved.astype(np.float32)).astype(np.float64)
    np.testing.assert_allclose(a @ R.T + [1.0, 2.0, 3.0], b, atol=2e-4)
    N = len(rest)
    # copy 0 is the simulated leaf as drawn: its midrib where it is, each row's sides pulled
    # towards it (the tip to a point), so the outline is the grid's, narrowed
    from clsway.render.foliage import OUTLINE
    grid = rest.reshape(-1, 4, 3, 3)                      # leaf, row (petiole first), across, xyz
    drawn = a[:N].astype(np.float64).reshape(-1, 4, 3, 3)
    np.testing.assert_allclose(drawn[:, :, 1], grid[:, :, 1], atol=1e-6)
    width = np.linalg.norm(drawn[:, :, 2] - drawn[:, :, 0], axis=-1) / np.linalg.norm(grid[:, :, 2] - grid[:, :, 0], axis=-1)
    np.testing.assert_allclose(width, np.broadcast_to(OUTLINE, width.shape), atol=1e-4)
    # copies stay within spread + a leaf length of their leaf
    anchor = np.repeat(rest, 1, axis=0)
    far = np.linalg.norm(a[N:].reshape(3, N, 3) - anchor[None], axis=2).max()
    assert far < 0.2 * math.sqrt(1 + 1 + 0.16) + 3 * conifer.leaf_length_median
    assert len(fol.triangles(conifer.leaf_triangles)) == 4 * len(conifer.leaf_triangles)


def test_preview_png_and_mp4(rendered, tmp_path):
    scene, folder, cache, _, _ = rendered
    from click.testing import CliRunner

    from clsway.cli import main
    import tomllib  # noqa: F401  (the CLI reads a scene file: write the tiny scene as TOML)
    toml = tmp_path / "tiny.toml"
    toml.write_text(_toml(scene))
    assert clsway.load_scene(toml).hash() == scene.hash()
    result = CliRunner().invoke(main, ["preview", str(toml), "--exr", str(folder / "exr" / "tiny.####.exr"),
                                       "--cache", str(folder / "cache"), "--png", str(tmp_path / "p.####.png"),
                                       "--mp4", str(tmp_path / "p.mp4"), "--wind"])
    assert result.exit_code == 0, result.output
    png = (tmp_path / "p.0001.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and int.from_bytes(png[16:20], "big") == W
    assert (tmp_path / "p.mp4").stat().st_size > 1000


def _toml(scene) -> str:
    """The scene as TOML (enough of a writer for the test's scene)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)
    lines = []
    for name, data in scene.to_dict().items():
        if isinstance(data, list):
            for item in data:
                lines.append(f"[[{name}]]")
                nested = {k: v for k, v in item.items() if isinstance(v, list) and v and isinstance(v[0], dict)}
                lines += [f"{k} = {value(v)}" for k, v in item.items() if k not in nested]
                for k, items in nested.items():
                    for sub in items:
                        lines.append(f"[[{name}.{k}]]")
                        lines += [f"{kk} = {value(vv)}" for kk, vv in sub.items()]
        else:
            lines.append(f"[{name}]")
            lines += [f"{k} = {value(v)}" for k, v in data.items() if not (isinstance(v, list) and v and isinstance(v[0], dict))]
    return "\n".join(lines) + "\n"


def test_render_cli_exit_codes(rendered, tmp_path):
    from click.testing import CliRunner

    from clsway.cli import main
    scene, folder, _, _, _ = rendered
    toml = tmp_path / "tiny.toml"
    toml.write_text(_toml(scene))
    run = lambda *args: CliRunner().invoke(main, ["render", str(toml), "--cache", str(folder / "cache"), *args])
    bad = run("-o", str(tmp_path / "o.####.exr"), "--resolution", "12by9")
    assert bad.exit_code == 2 and "WIDTHxHEIGHT" in bad.output
    bad = run("-o", str(tmp_path / "o.exr"))
    assert bad.exit_code == 2 and "needs one run of #" in bad.output
    other = tmp_path / "other.toml"
    other.write_text(_toml(scene).replace("seed = 3", "seed = 5", 1))
    bad = CliRunner().invoke(main, ["render", str(other), "--cache", str(folder / "cache"), "-o", str(tmp_path / "o.####.exr")])
    assert bad.exit_code == 1 and "another scene" in bad.output
    ok = run("-o", str(tmp_path / "o.####.exr"), "--frames", "2", "--resolution", "32x18", "--spp", "1", "--aovs", "none",
             "--quiet")
    assert ok.exit_code == 0, ok.output
    header, channels = exr_reader.read(tmp_path / "o.0002.exr")
    assert sorted(channels) == ["A", "B", "G", "R"] and header["dataWindow"] == (0, 0, 31, 17)
    assert not (tmp_path / "o.0001.exr").exists()


def test_run_simulates_then_renders(tmp_path):
    from click.testing import CliRunner

    from clsway.cli import main
    toml = tmp_path / "tiny.toml"
    toml.write_text(_toml(tiny_scene()))
    result = CliRunner().invoke(main, ["run", str(toml), "--cache", str(tmp_path / "cache"), "-o",
                                       str(tmp_path / "r.####.exr"), "--frames", "1", "--resolution", "32x18",
                                       "--spp", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    # the motion vectors (a default AOV) need one frame past each end: simulated, not rendered
    assert clsway.open_cache(tmp_path / "cache").frames == [0, 1, 2]
    assert not (tmp_path / "r.0000.exr").exists() and not (tmp_path / "r.0002.exr").exists()
    header, _ = exr_reader.read(tmp_path / "r.0001.exr")
    assert header["clsway/frame"] == 1
    assert header["clsway/vectors_forward"] == 1 and header["clsway/vectors_backward"] == 1
    # a range already cached is not extended (that would simulate it again for one vector): the
    # frame past its end renders with the forward vectors flagged missing
    again = CliRunner().invoke(main, ["run", str(toml), "--cache", str(tmp_path / "cache"), "-o",
                                      str(tmp_path / "r.####.exr"), "--frames", "1-2", "--resolution", "32x18",
                                      "--spp", "1", "--quiet"])
    assert again.exit_code == 0, again.output
    assert clsway.open_cache(tmp_path / "cache").frames == [0, 1, 2]
    assert exr_reader.read(tmp_path / "r.0002.exr")[0]["clsway/vectors_forward"] == 0


def test_the_scalar_fallback_renders_every_pass(rendered, tmp_path):
    """Without libLLVM the renderer falls back to Mitsuba's scalar variant: one lane, no
    lanewise select, no shape on a miss. Every pass must still come out (tiny: it is slow)."""
    scene, _, cache, _, _ = rendered
    render_sequence(scene, cache, str(tmp_path / "s.####.exr"), frames=[1], spp=1, resolution=(16, 9),
                    variant="scalar_rgb", progress=False, log=lambda _: None)
    header, ch = exr_reader.read(tmp_path / "s.0001.exr")
    assert sorted(ch) == CHANNELS and header["clsway/variant"] == "scalar_rgb"
    assert ch["A"].astype(float).max() == 1.0 and ch["tree.id"].max() == 1.0
    assert np.all(ch["sky.B"].astype(float) > 0)


def _top(template):
    class Top:
        leaf_vertex_leaf = template.leaf_vertex_leaf
        leaf_rest_positions = template.leaf_vertex_rest
        leaf_vertex_petiole = template.leaf_vertex_petiole
    return Top


def _leaf_area(positions, triangles):
    t = positions.astype(np.float64)[triangles]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return np.nansum(area)


def test_leaf_lod_keeps_the_leaf_area_and_never_pops(conifer):
    """Copies shrink with distance (NaN once gone: out of the BVH) and the leaves left grow: the
    leaf area of every leaf's group is what it was at any distance, near the camera nothing
    changes, and as the camera backs away by 2% a step no vertex jumps and nothing vanishes at a
    visible size."""
    from clsway.render.foliage import LeafLod
    fol = Foliage(_top(conifer), copies=4, spread=0.2, seed=1)
    rest = conifer.leaf_vertex_rest.astype(np.float32)
    tris = fol.triangles(conifer.leaf_triangles)
    full = fol.positions(rest)
    area = _leaf_area(full, tris)
    centre = rest.astype(np.float64).mean(0)
    lod = lambda d: LeafLod(centre + [0.0, 0.0, d], focal_px=1000.0, pixels=2.0)
    near = fol.positions(rest, lod(1.0))
    np.testing.assert_allclose(near, full, atol=1e-6)            # a leaf of ~14 cm is 140 px at 1 m
    far = fol.positions(rest, lod(1e5))
    N = len(rest)
    assert np.isnan(far[N:]).all() and np.isfinite(far[:N]).all()  # only the simulated leaf is left, grown
    assert _leaf_area(far, tris) == pytest.approx(area, rel=1e-4)
    previous, gone_before = None, 0
    length = float(np.median(fol.leaf_length))
    rendered = fol.rendered_leaf()
    for d in 20.0 * 1.02 ** np.arange(120):                        # 20 m to 210 m
        now = fol.positions(rest, lod(d))
        assert _leaf_area(now, tris) == pytest.approx(area, rel=1e-4), d
        if previous is not None:
            both = np.isfinite(now[:, 0]) & np.isfinite(previous[:, 0])
            assert np.abs(now[both] - previous[both]).max() < 0.1 * length, d
            vanished = np.isnan(now[:, 0]) & np.isfinite(previous[:, 0])
            if vanished.any():  # what vanished was already a speck: each such leaf under 3% of a leaf across
                which = rendered[vanished]
                for leaf in np.unique(which)[:50]:
                    pts = previous[rendered == leaf].astype(np.float64)
                    assert np.linalg.norm(pts.max(0) - pts.min(0)) < 0.03 * length, (d, leaf)
                gone_before += int(vanished.sum())
        previous = now
    assert gone_before > 0 and np.isnan(previous[N:]).mean() > 0.9


def test_leaf_size_grows_every_drawn_leaf_about_its_petiole(conifer):
    """Each rendered leaf is the same leaf scaled by its size (every distance within it times the
    size, its area times the square), the simulated leaf about its own petiole; the triangles
    stay; the scene's keys give conifer sprays their own size."""
    top = _top(conifer)
    rest = conifer.leaf_vertex_rest.astype(np.float32)
    tris = conifer.leaf_triangles
    leaves = int(conifer.leaf_vertex_leaf.max()) + 1
    size = np.where(np.arange(leaves) % 2 == 0, 1.0, 1.7)       # per leaf: half of them grown
    one, grown = Foliage(top, 3, 0.2, seed=1), Foliage(top, 3, 0.2, seed=1, size=size)
    a, b = one.positions(rest).astype(np.float64), grown.positions(rest).astype(np.float64)
    rendered = one.rendered_leaf()
    first = np.zeros(rendered.max() + 1, np.int64)
    first[rendered[::-1]] = np.arange(len(rendered))[::-1]      # each rendered leaf's first vertex
    span = lambda p: np.linalg.norm(p - p[first[rendered]], axis=1)
    expected = np.tile(size[conifer.leaf_vertex_leaf], 3)
    far = span(a) > 1e-3
    np.testing.assert_allclose(span(b)[far] / span(a)[far], expected[far], rtol=2e-3)
    petiole = conifer.leaf_vertex_petiole.astype(bool)           # the simulated leaf keeps its petiole
    N = len(rest)
    np.testing.assert_allclose(b[:N][petiole & (expected[:N] > 1)].mean(0), a[:N][petiole & (expected[:N] > 1)].mean(0), atol=1e-5)
    per_tri = lambda p, t: 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    t3 = one.triangles(tris)
    np.testing.assert_allclose(per_tri(b, t3), per_tri(a, t3) * expected[t3[:, 0]] ** 2, rtol=5e-3, atol=1e-9)
    # the keys: a broadleaf template and a conifer one, one tree each
    scene = clsway.Scene(trees=[clsway.TreeSpec(preset="broadleaf"), clsway.TreeSpec(preset="conifer")])
    scene.render.leaf_size, scene.render.conifer_leaf_size = 1.3, 2.2

    class Forest(top):
        tree_template = np.array([1, 0], np.int32)                  # tree 0 a conifer, tree 1 broadleaf
        leaf_vertex_tree = (conifer.leaf_vertex_leaf % 2).astype(np.int32)
    keyed = Foliage.for_scene(scene, Forest)
    np.testing.assert_allclose(keyed.size, np.where(np.arange(leaves) % 2 == 0, 2.2, 1.3))
    assert len(keyed.triangles(tris)) == scene.render.leaf_copies * len(tris)


def test_each_frame_is_placed_once(conifer):
    """A frame drawn beside its neighbours (motion vectors) is placed once and kept for the next
    two frames; another camera's level of detail is another placement."""
    from clsway.render.foliage import LeafLod
    fol = Foliage(_top(conifer), copies=2, spread=0.2, seed=1)
    rest = conifer.leaf_vertex_rest.astype(np.float32)
    first = fol.placed(5, rest)
    assert fol.placed(5, rest) is first
    np.testing.assert_array_equal(first, fol.positions(rest))
    lod = LeafLod(rest.mean(0) + [0.0, 0.0, 50.0], 1000.0, 2.0)
    assert fol.placed(5, rest, lod) is not first
    fol.placed(6, rest), fol.placed(7, rest)
    assert fol.placed(5, rest) is not first  # evicted: only the last three are kept


def test_every_drawn_leaf_faces_the_sky_and_its_underside_is_lighter(conifer):
    """The drawn triangles of every leaf face up at rest (its front, the upper side); the leaf
    BSDF's back, its underside, reflects more and is less saturated than its front (real
    undersides: 7-13% against 4.5%), and both sides still let light through."""
    from clsway.render.mitsuba_adapter import leaf_bsdf

    class Top:
        leaf_vertex_leaf = conifer.leaf_vertex_leaf
        leaf_rest_positions = conifer.leaf_vertex_rest
        leaf_vertex_petiole = conifer.leaf_vertex_petiole
    fol = Foliage(Top, copies=1, spread=0.0, seed=1)
    assert fol.facing_down(conifer.leaf_triangles).any()  # as modelled, some face the ground
    tris = fol.triangles(conifer.leaf_triangles).astype(np.int64)
    rest = conifer.leaf_vertex_rest.astype(np.float64)
    up = np.cross(rest[tris[:, 1]] - rest[tris[:, 0]], rest[tris[:, 2]] - rest[tris[:, 0]])[:, 1]
    per_leaf = np.bincount(conifer.leaf_vertex_leaf[tris[:, 0]], up)
    assert np.all(per_leaf >= 0)
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    spec = RenderSpec()
    bsdf = mi.load_dict(leaf_bsdf(spec, coloured=False))
    si = mi.SurfaceInteraction3f()
    si.sh_frame = mi.Frame3f([0.0, 0.0, 1.0])
    si.wavelengths = []
    ctx = mi.BSDFContext()

    def reflected(side: float, material=bsdf) -> np.ndarray:  # light and eye on one side, 24 degrees off the normal
        si.wi = mi.Vector3f(0.4, 0.0, side * 0.9165)
        return np.array(material.eval(ctx, si, mi.Vector3f(-0.4, 0.0, side * 0.9165))) / 0.9165

    def transmitted(side: float) -> np.ndarray:
        si.wi = mi.Vector3f(0.0, 0.0, side)
        return np.array(bsdf.eval(ctx, si, mi.Vector3f(0.0, 0.0, -side)))

    front, back = reflected(1.0), reflected(-1.0)
    luminance = lambda c: float(c @ [0.2126, 0.7152, 0.0722])
    saturation = lambda c: float((c.max() - c.min()) / c.max())
    assert luminance(back) > 1.3 * luminance(front)
    assert saturation(back) < 0.8 * saturation(front)
    assert luminance(transmitted(1.0)) > 0 and luminance(transmitted(-1.0)) > 0
    both_alike = mi.load_dict(leaf_bsdf(RenderSpec(underside_mix=0.0), coloured=False))
    np.testing.assert_allclose(reflected(1.0, both_alike), reflected(-1.0, both_alike), rtol=1e-5)
    np.testing.assert_allclose(reflected(1.0, both_alike), front, rtol=1e-5)


def test_the_sampler_seed_follows_the_camera_holds_and_render_seed_changes_it():
    from clsway.render.sequence import frame_seed, seed_frame
    assert frame_seed(3, 1) != frame_seed(3, 2)
    scene = clsway.load_scene(Path(__file__).resolve().parent.parent / "scenes" / "paper_forest.toml")
    points = np.zeros((1, 3))  # the paper shot's camera is held for frames 1-84, then dollies
    held = {mode: [seed_frame(scene.camera, mode, f, points, 16 / 9) for f in (1, 40, 84, 85, 86)]
            for mode in ("camera", "frame", "fixed")}
    assert held["camera"] == [0, 0, 0, 85, 86]
    assert held["frame"] == [1, 40, 84, 85, 86]
    assert held["fixed"] == [0, 0, 0, 0, 0]
    locked = tiny_scene()  # no keys: a camera that never moves
    assert {seed_frame(locked.camera, "camera", f, points, 16 / 9) for f in (1, 2, 9)} == {0}
    assert frame_seed(scene.scene.seed + 0, 0) != frame_seed(scene.scene.seed + 1, 0)
