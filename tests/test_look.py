"""The render's look: the procedural ground and the leaves' colours (NumPy, no renderer), and
the physical sun and sky through Mitsuba: the metered exposure puts the ground at mid-grey with
the sun high and low, the exposure key scales by 2^EV, the sky layer is the sky."""
import math

import numpy as np
import pytest

import clsway
from clsway.render import render_sequence
from clsway.render.look import DRY_SHARE, ground_textures, leaf_colours, periodic_noise
from clsway.scene import CameraKey, CameraSpec

import exr_reader

LUMA = np.array([0.2126, 0.7152, 0.0722])


def test_periodic_noise_tiles_without_a_seam_and_has_its_slope():
    n = periodic_noise(256, 2.0, seed=5)
    assert abs(n.mean()) < 1e-9 and n.std() == pytest.approx(1.0)
    # across the tile's edge the field steps like anywhere inside it (no seam)
    inside = np.abs(np.diff(n, axis=1)).mean()
    seam = np.abs(n[:, 0] - n[:, -1]).mean()
    assert 0.7 * inside < seam < 1.3 * inside
    # radially averaged power falls as f^-2 (fit over the middle of the band)
    p = np.abs(np.fft.rfft2(n)) ** 2
    f = np.sqrt(np.fft.fftfreq(256)[:, None] ** 2 + np.fft.rfftfreq(256)[None, :] ** 2)
    band = (f > 0.02) & (f < 0.2)
    slope = np.polyfit(np.log(f[band]), np.log(p[band]), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.15)
    # a band-limited tile has nothing at the tile's own scale
    cut = periodic_noise(256, 2.0, seed=5, largest=32)
    q = np.abs(np.fft.rfft2(cut)) ** 2
    assert q[(f > 0) & (f < 1 / 32 - 1e-9)].max() < 1e-20 * q.max()


def test_the_ground_keeps_its_colour_and_its_share_of_dry_patches():
    colour = np.array([0.17, 0.20, 0.09])
    g = ground_textures(colour, 1.0, seed=7, size=256, mask_size=256)
    grass = g.grass_albedo.reshape(-1, 3)
    np.testing.assert_allclose(grass.mean(0), colour, rtol=0.12)       # the key is the grass's mean
    assert 0.15 < grass[:, 1].std() / grass[:, 1].mean() < 0.5         # clumps show
    assert abs((g.dry_mask > 0.5).mean() - DRY_SHARE) < 0.05
    assert g.soil_albedo[..., 0].mean() > g.soil_albedo[..., 1].mean()  # dry reads warmer than grass
    flat = ground_textures(colour, 0.0, seed=7, size=64, mask_size=64)
    np.testing.assert_allclose(flat.grass_albedo, np.broadcast_to(colour, flat.grass_albedo.shape), atol=1e-7)
    assert flat.dry_mask.max() == 0
    again = ground_textures(colour, 1.0, seed=7, size=256, mask_size=256)
    assert np.array_equal(again.grass_albedo, g.grass_albedo)          # every process draws the same ground
    assert not np.array_equal(ground_textures(colour, 1.0, seed=8, size=256, mask_size=256).grass_albedo, g.grass_albedo)


def test_leaf_colours_vary_more_between_trees_than_within_a_crown():
    base = np.tile([0.16, 0.30, 0.07], (40, 1))
    leaf_tree = np.repeat(np.arange(40), 200)
    c = leaf_colours(base, leaf_tree, len(leaf_tree), copies=2, variation=0.15, seed=1)
    assert c.shape == (2 * len(leaf_tree), 3)
    g = np.log(c[:, 1]).reshape(2, 40, 200)
    between = g.mean(axis=(0, 2)).std()
    within = g.std(axis=(0, 2)).mean()
    assert 0.08 < between < 0.2 and 0.04 < within < 0.12 and between > 1.4 * within
    assert np.abs(np.log(c[:, 1]).mean() - np.log(0.30)) < 0.05           # centred on the key
    np.testing.assert_array_equal(leaf_colours(base, leaf_tree, len(leaf_tree), 2, 0.0, 1),
                                  np.tile(base[leaf_tree], (2, 1)).astype(np.float32))


@pytest.fixture(scope="module")
def ground_scene(tmp_path_factory):
    """The render tests' tiny scene seen from above the ground, and its cache."""
    from test_render import tiny_scene
    folder = tmp_path_factory.mktemp("look")
    scene = tiny_scene()
    scene.time.frames = "1"
    cache = clsway.simulate(scene, folder / "cache", progress=False)
    scene.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 6.0, 14.0), target=(0.0, 0.0, 2.0), fov=50.0)])
    return scene, cache, folder


def _render(scene, cache, folder, name, **render):
    for k, v in render.items():
        setattr(scene.render, k, v)
    out = str(folder / name / "f.####.exr")
    render_sequence(scene, cache, out, frames=[1], spp=16, aovs=["Z", "tree", "sky"], progress=False, log=lambda _: None)
    return exr_reader.read(folder / name / "f.0001.exr")


def test_the_metered_ground_reads_mid_grey_with_the_sun_high_and_low(ground_scene):
    scene, cache, folder = ground_scene
    albedo = float(np.dot(scene.render.ground_color, LUMA))
    metered = {}
    for elevation in (60.0, 10.0):
        header, ch = _render(scene, cache, folder, f"sun{elevation:g}", sun_elevation=elevation, sun_azimuth=0.0,
                             exposure=None)
        ground = (ch["tree.id"] == 0) & (ch["A"].astype(float) > 0.999) & (ch["Z"] < 100)
        y = np.stack([ch[c].astype(float) for c in "RGB"], -1)[ground] @ LUMA
        assert ground.sum() > 500
        # sunlit ground (the tree's shadow is a few pixels): an 18% card would read 0.18, so the
        # ground reads its own albedo; the issue asks +-1 stop, metering holds it within 10%
        lit = np.median(y)
        assert albedo / 2 < lit < albedo * 2 and lit == pytest.approx(albedo, rel=0.1), (elevation, lit, albedo)
        metered[elevation] = header["clsway/exposure"]
        assert header["clsway/exposure_metered"] == 1
    # physically the low sun lights the ground 2-3 stops less (sin 10 / sin 60 and a longer air path)
    assert 1.5 < metered[10.0] - metered[60.0] < 3.5, metered
    # render.exposure fixes the scale: one stop more doubles every pixel
    h1, a = _render(scene, cache, folder, "ev_a", sun_elevation=60.0, exposure=metered[60.0])
    h2, b = _render(scene, cache, folder, "ev_b", sun_elevation=60.0, exposure=metered[60.0] + 1.0)
    assert h1["clsway/exposure_metered"] == 0 and h2["clsway/exposure"] == pytest.approx(metered[60.0] + 1.0)
    for c in ("R", "G", "sky.B"):
        x, z = a[c].astype(float), b[c].astype(float)
        assert np.median(z[x > 0.01] / x[x > 0.01]) == pytest.approx(2.0, rel=0.01)


def test_the_sky_layer_is_the_sky_and_is_blue_overhead(ground_scene):
    scene, cache, folder = ground_scene
    scene.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 2.0, 14.0), target=(0.0, 12.0, 0.0), fov=60.0)])
    header, ch = _render(scene, cache, folder, "sky", sun_elevation=40.0, sun_azimuth=180.0, exposure=None)
    sky = np.stack([ch[f"sky.{c}"].astype(float) for c in "RGB"], -1)
    top, low = sky[0].mean(0), sky[-1].mean(0)
    assert top[2] > top[0] * 1.3  # blue overhead
    assert low[2] / low[0] < top[2] / top[0]  # paler towards the horizon
    # where only sky is seen, the beauty (emitters hidden) is empty and the sky layer carries it
    open_sky = ch["A"].astype(float) == 0
    assert open_sky.sum() > 100 and np.all(sky[open_sky].sum(-1) > 0)


def test_russian_roulette_keeps_the_mean_brightness(ground_scene):
    scene, cache, folder = ground_scene
    scene.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 6.0, 14.0), target=(0.0, 3.0, 0.0), fov=50.0)])
    scene.render.sun_elevation, scene.render.exposure, scene.render.max_depth = 40.0, 0.0, 6
    mean, image = {}, {}
    for rr in (1, 6):  # from the first bounce on, and never (6 = max_depth: no bounce reaches it)
        scene.render.rr_depth = rr
        out = folder / f"rr{rr}" / "f.####.exr"
        render_sequence(scene, cache, str(out), frames=[1], spp=64, resolution=(96, 54), aovs=[], half=False,
                        progress=False, log=lambda _: None)
        _, ch = exr_reader.read(folder / f"rr{rr}" / "f.0001.exr")
        image[rr] = np.stack([ch[c] for c in "RGB"], -1).astype(float)
        mean[rr] = image[rr].mean()
    scene.render.rr_depth = 2
    assert not np.array_equal(image[1], image[6])  # the roulette did end paths
    # unbiased: 330 k samples put the mean within ~0.2% of its value; a roulette that ended paths
    # without weighting the survivors would lose most of the indirect light, several per cent
    assert mean[1] == pytest.approx(mean[6], rel=0.01), mean


def test_old_light_keys_say_what_replaced_them(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("[render]\nsun_intensity = 3.0\n")
    with pytest.raises(clsway.SceneError, match=r"old.toml: render.sun_intensity: replaced by render.sun_scale"):
        clsway.load_scene(path)


def test_light_groups_add_up_and_the_shadow_pass_is_where_the_sun_is_blocked(ground_scene):
    scene, cache, folder = ground_scene
    scene.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 6.0, 14.0), target=(0.0, 0.0, 2.0), fov=50.0)])
    out = str(folder / "groups" / "f.####.exr")
    # the sun behind the tree: its shadow falls towards the camera, across the view
    for k, v in dict(sun_elevation=40.0, sun_azimuth=180.0, exposure=None, light_groups=True, aov_spp=16).items():
        setattr(scene.render, k, v)
    render_sequence(scene, cache, out, frames=[1], spp=16, aovs=["shadow", "tree"], half=False, progress=False,
                    log=lambda _: None)
    scene.render.light_groups, scene.render.aov_spp = False, 2
    _, ch = exr_reader.read(folder / "groups" / "f.0001.exr")
    for c in "RGB":  # the beauty is the two groups' sum
        np.testing.assert_allclose(ch[c], ch[f"sun.{c}"] + ch[f"skylight.{c}"], rtol=1e-6, atol=1e-7)
    ground, shadow = ch["ground.matte"], ch["ground.shadow"]
    assert np.all(shadow <= ground + 1e-6) and ground.max() == 1.0
    lit, dark = (ground == 1) & (shadow == 0), (ground == 1) & (shadow == 1)
    assert lit.sum() > 200 and dark.sum() > 20, (lit.sum(), dark.sum())
    sun = np.stack([ch[f"sun.{c}"] for c in "RGB"], -1) @ LUMA
    sky = np.stack([ch[f"skylight.{c}"] for c in "RGB"], -1) @ LUMA
    # in the forest's shadow the sun's group keeps only what the sparse crown lets through and
    # its bounces, and falls with the shadow's share of the pixel; the sky's barely changes
    seen = ground == 1
    assert np.median(sun[dark]) < 0.35 * np.median(sun[lit])
    assert np.corrcoef(shadow[seen], sun[seen])[0, 1] < -0.6
    assert np.median(sky[dark]) > 0.5 * np.median(sky[lit])
    assert np.mean(ch["tree.id"][seen] != 0) < 0.01  # (the ID pass is one other sample: a twig now and then)


def test_denoise_brings_a_few_samples_near_many(ground_scene):
    pytest.importorskip("pyoidn")  # the test extra installs it; a user without the denoise extra gets the error below
    scene, cache, folder = ground_scene
    scene.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 6.0, 14.0), target=(0.0, 3.0, 0.0), fov=50.0)])
    scene.render.sun_elevation, scene.render.exposure = 40.0, None
    args = dict(frames=[1], resolution=(128, 72), aovs=["albedo", "N"], half=False, progress=False, log=lambda _: None)
    scene.render.denoise = True
    render_sequence(scene, cache, str(folder / "dn" / "f.####.exr"), spp=4, **args)
    scene.render.denoise = False
    render_sequence(scene, cache, str(folder / "ref" / "f.####.exr"), spp=256, **args)
    _, noisy = exr_reader.read(folder / "dn" / "f.0001.exr")
    _, ref = exr_reader.read(folder / "ref" / "f.0001.exr")
    rgb = lambda ch, prefix="": np.stack([ch[f"{prefix}{c}"] for c in "RGB"], -1).astype(float)
    err_raw = np.sqrt(np.mean((rgb(noisy) - rgb(ref)) ** 2))
    err_dn = np.sqrt(np.mean((rgb(noisy, "denoised.") - rgb(ref)) ** 2))
    assert err_dn < 0.6 * err_raw, (err_dn, err_raw)
    assert abs(rgb(noisy, "denoised.").mean() - rgb(ref).mean()) < 0.05 * rgb(ref).mean()  # no shift in level


def test_bark_has_furrows_running_up_the_trunk():
    from clsway.render.look import bark_texture
    colour = np.array([0.22, 0.16, 0.11])
    bark = bark_texture(colour, 1.0, seed=3, size=128)
    np.testing.assert_allclose(np.exp(np.log(bark).mean(axis=(0, 1))), colour, rtol=0.15)
    shade = np.log(bark[..., 0])
    up = np.abs(np.diff(shade, axis=0)).mean()      # rows run up the trunk
    around = np.abs(np.diff(shade, axis=1)).mean()
    assert around > 2.0 * up, (around, up)
    np.testing.assert_allclose(bark_texture(colour, 0.0, seed=3, size=32), np.broadcast_to(colour, (32, 32, 3)), atol=1e-7)
