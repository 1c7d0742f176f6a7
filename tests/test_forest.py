import numpy as np
import pytest

import clsway
from clsway.forest import build_forest, poisson_disk


def test_poisson_disk_keeps_its_distance_and_fills_the_area():
    rng = np.random.default_rng(0)
    pts = poisson_disk(60.0, 40.0, 5.0, rng)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
    assert d.min() >= 5.0
    assert np.all(np.abs(pts) <= [30, 20])
    # Maximal: Bridson's sampler packs about 0.5-0.7 of the hexagonal density.
    assert len(pts) > 0.45 * (60 * 40) / (5.0 ** 2 * np.sqrt(3) / 2)


def test_forest_is_seeded_and_varied():
    scene = clsway.Scene(forest=clsway.ForestSpec(count=20, area=(80, 80), min_spacing=6),
                         trees=[clsway.TreeSpec(preset="broadleaf", variants=2), clsway.TreeSpec(preset="conifer")]).validate()
    a, b = build_forest(scene), build_forest(scene)
    np.testing.assert_array_equal(a.tree_transform, b.tree_transform)
    np.testing.assert_array_equal(a.tree_template, b.tree_template)
    assert len(a.templates) == 3 and set(a.tree_template.tolist()) == {0, 1, 2}
    assert a.tree_scale.min() >= 0.85 and a.tree_scale.max() <= 1.15 and a.tree_scale.std() > 0
    xz = a.tree_position[:, [0, 2]]
    d = np.linalg.norm(xz[:, None] - xz[None], axis=2) + np.eye(20) * 1e9
    assert d.min() >= 6
    # Template vertices land where the transform says: scale, turn about Y, move.
    m = a.tree_transform[3].reshape(3, 4)
    assert np.allclose(m[:, :3] @ m[:, :3].T, np.eye(3) * a.tree_scale[3] ** 2, atol=1e-5)
    assert np.allclose(m[1, :3], [0, a.tree_scale[3], 0])


def test_too_many_trees_is_a_scene_error():
    scene = clsway.Scene(forest=clsway.ForestSpec(count=50, area=(20, 20), min_spacing=6)).validate()
    with pytest.raises(clsway.SceneError, match="forest.count: only .* trees fit"):
        build_forest(scene)
    with pytest.raises(clsway.SceneError, match="forest.area"):
        build_forest(clsway.Scene(forest=clsway.ForestSpec(count=3)).validate())


TWIG_OBJ = "v 0 0 0\nv 0.1 0 0\nv 0 1 0\nv 0 1 0.1\nv {x} 1 0\nv 0 1.2 0\nusemtl bark\nf 1 2 3\nusemtl leaf\nf 4 5 6\n"


def test_an_edited_obj_is_read_again_and_templates_are_not_shared_mutably(tmp_path):
    """A long `clsway edit` rebuilds after the artist saves the OBJ: the edit is seen even when it
    keeps the file's size and modification time (a copy with `cp -p`, a coarse file system
    clock), and no build can change the trees another build was handed."""
    import os

    from clsway.forest import build_templates
    obj = tmp_path / "twig.obj"
    obj.write_text(TWIG_OBJ.format(x="0.2"))
    (tmp_path / "s.toml").write_text('[trees]\nobj = "twig.obj"\n')
    stamp = obj.stat()
    first = build_templates(clsway.load_scene(tmp_path / "s.toml"))[0][0]
    obj.write_text(TWIG_OBJ.format(x="0.3"))
    os.utime(obj, ns=(stamp.st_atime_ns, stamp.st_mtime_ns))
    second = build_templates(clsway.load_scene(tmp_path / "s.toml"))[0][0]
    assert first.leaf_vertex_rest[:, 0].max() == pytest.approx(0.2)
    assert second.leaf_vertex_rest[:, 0].max() == pytest.approx(0.3)

    again = build_templates(clsway.load_scene(tmp_path / "s.toml"))[0][0]
    assert again.leaf_vertex_rest is second.leaf_vertex_rest  # unchanged, so cached
    for array in again.arrays().values():
        with pytest.raises(ValueError, match="read-only"):
            array[...] = 0
    again.name = "renamed"
    assert build_templates(clsway.load_scene(tmp_path / "s.toml"))[0][0].name == "twig.0"
