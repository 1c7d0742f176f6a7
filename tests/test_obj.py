import numpy as np
import pytest

import clsway
from clsway.lattice import build_lattice
from clsway.trees.obj import ObjError, load_obj, save_obj


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory, conifer):
    path = tmp_path_factory.mktemp("obj") / "conifer.obj"
    save_obj(conifer, path)
    return path, load_obj(path)


def test_round_trip_keeps_leaves_and_polygons(round_trip, conifer):
    _, imported = round_trip
    c, g = imported.counts(), conifer.counts()
    for k in ("leaves", "leaf_polygons", "leaf_vertices", "branch_polygons", "branch_vertices", "branch_triangles"):
        assert c[k] == g[k], k
    # Same leaf grids, so the same springs (structural + shear + bend), found from the mesh alone.
    assert c["leaf_springs"] == g["leaf_springs"]
    rest = lambda t: np.linalg.norm(t.leaf_vertex_rest[t.spring_pair[:, 0]] - t.leaf_vertex_rest[t.spring_pair[:, 1]], axis=1)
    np.testing.assert_allclose(np.sort(rest(imported)), np.sort(rest(conifer)), rtol=1e-4, atol=2e-6)  # OBJ keeps 6 decimals


def test_imported_skeleton_is_a_hierarchy_that_holds_the_mesh(round_trip):
    _, t = round_trip
    t.check()
    assert 50 < t.bone_count < 5000
    assert t.bone_head[0][1] == pytest.approx(t.branch_vertex_rest[:, 1].min(), abs=1e-5)
    # Every bone lies inside the branch mesh's extent; every branch vertex is near its bone.
    b = t.branch_vertex_bones[:, 0]
    a, e, v = t.bone_head[b].astype(float), t.bone_tail[b].astype(float), t.branch_vertex_rest.astype(float)
    s = np.clip(np.sum((v - a) * (e - a), 1) / np.maximum(np.sum((e - a) ** 2, 1), 1e-12), 0, 1)
    assert np.percentile(np.linalg.norm(a + (e - a) * s[:, None] - v, axis=1), 99) < 0.6


def test_imported_leaves_have_petioles_and_weights(round_trip):
    _, t = round_trip
    starts = t.leaf_vertex_start
    for leaf in range(0, t.leaf_count, 97):
        w = t.leaf_vertex_weight[starts[leaf]:starts[leaf + 1]]
        pet = t.leaf_vertex_petiole[starts[leaf]:starts[leaf + 1]]
        assert w.max() == pytest.approx(1.0) and w.min() == pytest.approx(0.0) and pet.any()
    # The petiole sits at its twig: close to the segment of the bone it is tied to.
    first_pet = np.array([starts[i] + np.argmax(t.leaf_vertex_weight[starts[i]:starts[i + 1]]) for i in range(t.leaf_count)])
    assert np.median(_distance_to_bone(t, t.leaf_vertex_rest[first_pet], t.leaf_bone)) < 0.15
    build_lattice(t)  # registers every leaf vertex and tip


def test_scene_with_obj_simulates(round_trip, tmp_path):
    path, _ = round_trip
    scene_file = tmp_path / "s.toml"
    scene_file.write_text(f'[trees]\nobj = "{path.name}"\n[time]\nframes = "1"\n')
    (tmp_path / path.name).write_bytes(path.read_bytes())
    sim = clsway.Simulation(clsway.load_scene(scene_file))
    frame = next(sim.run([1]))
    assert frame.leaf_positions.shape == sim.topology.leaf_rest_positions.shape


TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 2 0\nv 1 2 0\nv 0 3 0\n"


@pytest.mark.parametrize("text, message", [
    (TRI + "f 1 2 3\nf 4 5 6\n", "neither material (usemtl) nor group"),
    (TRI + "usemtl bark\nf 1 2 3\nf 4 5 6\n", "no leaf faces: no material or group name contains any of"),
    (TRI + "usemtl leaf\nf 1 2 3\nf 4 5 6\n", "no branch faces"),
    (TRI + "usemtl bark\nf 1 2 x\n", ":8: cannot parse 'f 1 2 x'"),
    (TRI + "usemtl bark\nf 1 2 9\n", "refers to vertex 9, but there are 6"),
    ("# empty\n", "no vertices"),
])
def test_bad_obj_says_what_is_wrong(tmp_path, text, message):
    p = tmp_path / "t.obj"
    p.write_text(text)
    with pytest.raises(ObjError) as info:
        load_obj(p)
    assert message in str(info.value) and str(p) in str(info.value)


def test_group_names_work_like_materials(tmp_path):
    p = tmp_path / "g.obj"
    p.write_text(TRI + "g trunk\nf 1 2 3\ng Leaves_01\nf 4 5 6\n")
    t = load_obj(p)
    assert t.leaf_count == 1 and t.branch_polygon_count == 1


def _distance_to_bone(t, points, bones):
    head, tail = t.bone_head[bones].astype(np.float64), t.bone_tail[bones].astype(np.float64)
    seg = tail - head
    u = np.clip(np.einsum("nk,nk->n", points - head, seg) / np.maximum(np.einsum("nk,nk->n", seg, seg), 1e-30), 0, 1)
    return np.linalg.norm(points - (head + seg * u[:, None]), axis=1)
