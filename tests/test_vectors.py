"""Motion vectors in the EXR: a camera pan by a known amount gives, on the ground, the vectors
its two camera matrices (read back from the EXR headers) predict; a camera that holds still gives
zeros on the ground; a neighbour frame missing from the cache gives zeros and says so."""
import numpy as np
import pytest

import clsway
from clsway.render import render_sequence
from clsway.scene import CameraKey, CameraSpec, RenderSpec

import exr_reader

W, H = 96, 54


def pan_scene():
    # keys at frames 1 and 3: the camera turns right between them, then holds (frames 3 and 4 alike)
    keys = [CameraKey(frame=1, position=(0, 1.5, 14), target=(-1.0, 1.2, 0), fov=50.0),
            CameraKey(frame=3, position=(0, 1.5, 14), target=(1.0, 1.2, 0), fov=50.0)]
    return clsway.Scene(scene=clsway.SceneInfo(name="pan", seed=4),
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0, frames="1-4"),
                        trees=[clsway.TreeSpec(preset="conifer")], camera=CameraSpec(keys=keys),
                        render=RenderSpec(resolution=(W, H), spp=1, aov_spp=1, leaf_copies=1,
                                          aovs=["Z", "tree", "vectors"])).validate()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("vectors")
    scene = pan_scene()
    cache = clsway.simulate(scene, folder / "cache", progress=False, checkpoint_minutes=0)
    render_sequence(scene, cache, str(folder / "pan.####.exr"), frames=[1, 2, 3], progress=False, log=lambda _: None)
    return {f: exr_reader.read(folder / f"pan.{f:04d}.exr") for f in (1, 2, 3)}


def _ground_vectors(header, other):
    """Per pixel centre: where the ground point (y = 0) seen there is in frame ``other``'s image,
    minus where it is now, in pixels (+u right, +v up), from the two worldToNDC matrices."""
    now, then = np.asarray(header["worldToNDC"], np.float64), np.asarray(other["worldToNDC"], np.float64)
    x, y = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    ndc = np.stack([x / W * 2 - 1, 1 - y / H * 2], -1)
    inv = np.linalg.inv(now)
    near = np.c_[ndc.reshape(-1, 2), -np.ones(W * H), np.ones(W * H)] @ inv.T
    far = np.c_[ndc.reshape(-1, 2), np.ones(W * H), np.ones(W * H)] @ inv.T
    a, b = near[:, :3] / near[:, 3:], far[:, :3] / far[:, 3:]
    t = a[:, 1] / (a[:, 1] - b[:, 1])
    ground = a + t[:, None] * (b - a)
    p = np.c_[ground, np.ones(len(ground))] @ then.T
    there = p[:, :2] / p[:, 3:]
    du = (there[:, 0] - ndc.reshape(-1, 2)[:, 0]) * W / 2
    dv = (there[:, 1] - ndc.reshape(-1, 2)[:, 1]) * H / 2
    return du.reshape(H, W), dv.reshape(H, W)


def _ground_depth(header):
    """Per pixel centre: the camera depth of the ground (y = 0) seen there (inf above the horizon)."""
    inv = np.linalg.inv(np.asarray(header["worldToNDC"], np.float64))
    x, y = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    ndc = np.stack([x / W * 2 - 1, 1 - y / H * 2], -1).reshape(-1, 2)
    a = np.c_[ndc, -np.ones(W * H), np.ones(W * H)] @ inv.T
    b = np.c_[ndc, np.ones(W * H), np.ones(W * H)] @ inv.T
    a, b = a[:, :3] / a[:, 3:], b[:, :3] / b[:, 3:]
    t = a[:, 1] / (a[:, 1] - b[:, 1])
    ground = a + t[:, None] * (b - a)
    depth = -(np.c_[ground, np.ones(len(ground))] @ np.asarray(header["worldToCamera"], np.float64).T)[:, 2]
    return np.where((t > 0) & (b[:, 1] < a[:, 1]), depth, np.inf).reshape(H, W)


def _ground_mask(header, channels):
    """Pixels of open ground: where the Z pass saw the ground plane itself (its depth within 5% of
    the plane's at the pixel centre, which a jittered sample at grazing angles is not, nearer than 100 m: not the sky at the horizon, not a needle), and no tree in or
    next to the pixel in the one-sample pass (its silhouettes differ from the Z pass's)."""
    depth = _ground_depth(header)
    tree = channels["tree.id"] > 0
    near_tree = tree.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near_tree |= np.roll(np.roll(tree, dy, 0), dx, 1)
    return (depth < 100.0) & (np.abs(channels["Z"] - depth) < 0.05 * depth) & ~near_tree


def test_a_pan_gives_the_vectors_its_camera_matrices_predict(rendered):
    header, channels = rendered[2]
    assert header["clsway/vectors_forward"] == 1 and header["clsway/vectors_backward"] == 1
    ground = _ground_mask(header, channels)
    assert ground.sum() > 0.2 * W * H
    for name, other in (("forward", 3), ("backward", 1)):
        du, dv = _ground_vectors(header, rendered[other][0])
        u, v = channels[f"{name}.u"], channels[f"{name}.v"]
        assert channels[f"{name}.u"].dtype == np.float32
        # the pan moves the ground several pixels sideways; within a twentieth of a pixel of the
        # prediction (the pass's sample lies anywhere in its pixel; the prediction is at its centre)
        assert np.abs(du[ground]).mean() > 3.0
        np.testing.assert_allclose(u[ground], du[ground], atol=0.05)
        np.testing.assert_allclose(v[ground], dv[ground], atol=0.05)
    # the pan is right, so the ground moves left: forward u < 0, backward u > 0
    assert channels["forward.u"][ground].mean() < -3 and channels["backward.u"][ground].mean() > 3


def test_sky_and_a_still_camera_give_zeros_and_a_missing_frame_says_so(rendered):
    header, channels = rendered[3]  # the camera holds from frame 3 to 4
    ground = _ground_mask(header, channels)
    assert np.all(channels["forward.u"][ground] == 0) and np.all(channels["forward.v"][ground] == 0)
    above = np.isinf(_ground_depth(header))
    above[:-1] &= above[1:]  # and the row below too: a pixel the horizon crosses may be sampled on the ground
    sky = above & (channels["tree.id"] == 0)  # the vectors' own pass saw no tree there
    assert sky.sum() > 0 and np.all(channels["backward.u"][sky] == 0) and np.all(channels["forward.v"][sky] == 0)
    trees = channels["tree.id"] > 0
    assert np.abs(channels["forward.u"][trees]).max() > 0  # the tree sways while the camera stands
    header1, channels1 = rendered[1]  # frame 0 is not in the cache
    assert header1["clsway/vectors_backward"] == 0 and header1["clsway/vectors_forward"] == 1
    assert np.all(channels1["backward.u"] == 0) and np.all(channels1["backward.v"] == 0)
    assert np.abs(channels1["forward.u"]).max() > 1.0
