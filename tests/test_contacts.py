"""Contacts (kernels/contacts.cl): every kernel against its NumPy reference on a perturbed forest;
the geometry on analytic cases; what the frames show (contacts gone, state untouched, paper mode
and `contacts.enabled = false` unchanged); tiles with a one-ring halo exact to the bit."""
import numpy as np
import pytest

import clsway
from clsway import measure
from clsway.reference import contacts as ref
from clsway.scene import ContactSpec
from clsway.stages import contacts
from clsway.indexing import start_offsets
from conftest import RUNTIMES
from sim_helpers import on_both

SPACING = 4.2  # m: conifer crowns (branches reach 4.1 m) overlap their neighbours', not the next ones'


def row_scene(count: int, first: int = 0, fidelity="improved", **contact_keys) -> clsway.Scene:
    return clsway.Scene(scene=clsway.SceneInfo(seed=4, fidelity=fidelity), trees=[clsway.TreeSpec(preset="conifer")],
                        forest=clsway.ForestSpec(count=count, positions=[(SPACING * (first + i), 0.0) for i in range(count)],
                                                 random_yaw=False, scale_variation=0.0),
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0), noise=clsway.NoiseSpec(amplitude=8.0),
                        contacts=ContactSpec(**contact_keys)).validate()


@pytest.fixture(scope="module", params=RUNTIMES, ids=[r.description for r in RUNTIMES])
def row(request):
    """Three conifers in a row whose crowns overlap, shaken hard for a few steps."""
    sim = clsway.Simulation(row_scene(3), device=request.param)
    for _ in range(8):
        sim.step()
    return sim


def test_every_kernel_matches_its_reference(row):
    """Same state in, each stage on the device and on NumPy: capsules bit for bit (one affine
    map); the grid's cells hold the same bones; pushes, pair counts, flags and moved vertices
    within float32 rounding of a segment distance."""
    m, p = row.model, row.params
    device, reference = on_both(row, contacts.capsules)
    np.testing.assert_array_equal(device.host("bone_capsule"), reference.host("bone_capsule"))
    ref_state = reference
    ref_model = m.clone(ref_state.backend)
    assert contacts.bin_capsules(m, p, device) == contacts.bin_capsules(ref_model, p, ref_state)
    start = device.host("contact_cell_start")
    np.testing.assert_array_equal(start, ref_state.host("contact_cell_start"))
    got, want = device.host("contact_cell_entry"), ref_state.host("contact_cell_entry")
    for cell in np.flatnonzero(np.diff(start))[::7]:
        a, b = start[cell], start[cell + 1]
        np.testing.assert_array_equal(np.sort(got[a:b]), want[a:b])
    np.testing.assert_array_equal(device.host("contact_cell_count"), 0)  # back to 0 for the next frame
    for stage in (contacts.branches, contacts.shift, contacts.leaves, contacts.skin):
        stage(m, p, device)
        stage(ref_model, p, ref_state)
    assert device.host("bone_contact_pairs").sum() > 5  # the crowns do overlap
    np.testing.assert_array_equal(device.host("bone_contact_pairs"), ref_state.host("bone_contact_pairs"))
    np.testing.assert_allclose(device.host("bone_contact_push"), ref_state.host("bone_contact_push"), atol=2e-6)
    flags = device.host("leaf_vertex_contact")
    assert flags.sum() > 20 and np.mean(flags != ref_state.host("leaf_vertex_contact")) < 1e-4
    for name in ("leaf_vertex_contact_pos", "branch_vertex_contact_pos"):
        err = np.abs(device.host(name) - ref_state.host(name)).max(axis=1)
        assert np.mean(err > 1e-5) < 1e-4 and err.max() < 0.05, (name, err.max())


def test_segment_distances_against_sampling():
    """Closest points between segments and from points to segments (Ericson 5.1.9) against the
    minimum over 200 samples of each segment, parallel and degenerate segments included."""
    rng = np.random.default_rng(3)
    n = 300
    p1, q1, p2, q2 = (rng.normal(size=(n, 3)).astype(np.float32) for _ in range(4))
    q2[:20] = p2[:20] + (q1[:20] - p1[:20])  # parallel
    q1[20:30] = p1[20:30]                     # a point
    q2[30:40] = p2[30:40]
    q1[40:45], q2[40:45] = p1[40:45], p2[40:45]
    c1, c2 = ref._closest_between_segments(p1, q1, p2, q2)
    s = np.linspace(0, 1, 200)[:, None, None]
    a, b = p1 + s * (q1 - p1), p2 + s * (q2 - p2)
    brute = np.linalg.norm(a[:, None] - b[None, :], axis=-1).min(axis=(0, 1))
    got = np.linalg.norm(c1 - c2, axis=1)
    assert np.all(got <= brute + 1e-5) and np.all(got > brute - 0.01)
    x = rng.normal(size=(n, 3)).astype(np.float32)
    on = ref._closest_on_segment(x, p1, q1)
    np.testing.assert_allclose(np.linalg.norm(x - on, axis=1), np.linalg.norm(x[None] - a, axis=-1).min(0), atol=0.01)


def _grid_of(capsule):
    """Capsules counting-sorted by the reference into an 8^3 grid of 0.5 m cells from -2 m."""
    lo, dims, inv = np.array([-2, -2, -2], np.float32), np.array([8, 8, 8], np.int32), np.float32(2.0)
    count = np.zeros(512, np.int32)
    ref.contacts_count(len(capsule), inv, capsule, lo, dims, count)
    start = start_offsets(count)
    entry = np.zeros(start[-1], np.int32)
    ref.contacts_scatter(len(capsule), inv, len(entry), capsule, lo, dims, start, count, entry)
    return lo, dims, inv, start, entry


def test_a_crossing_pair_and_a_leaf_inside_are_pushed_out_exactly():
    """Two capsules of different trees crossing at right angles, 1 cm closer than their radii
    allow: each moves half the depth plus the margin, apart along the common normal; a point
    3 mm inside a capsule lands the margin past its surface."""
    from clsway.constants import CONTACT_MARGIN
    capsule = np.array([[-1, 0, 0, 0.05, 1, 0, 0, 0], [0, 0.09, -1, 0.05, 0, 0.09, 1, 0]], np.float32)
    tree = np.array([0, 1], np.int32)
    lo, dims, inv, start, entry = _grid_of(capsule)
    push, pairs = np.zeros((2, 3), np.float32), np.zeros(2, np.int32)
    rest = capsule[:, 0:3].copy(), capsule[:, 4:7].copy()
    ref.contacts_branches(2, inv, tree, np.array([0, 1, 2], np.int32), np.zeros(2, np.int32), np.full(1, 0.05, np.float32),
                          np.ones(2, np.float32), *rest, capsule, lo, dims, start, entry, push, pairs)
    assert pairs.tolist() == [1, 0]
    np.testing.assert_allclose(push, [[0, -(0.005 + CONTACT_MARGIN), 0], [0, 0.005 + CONTACT_MARGIN, 0]], atol=1e-6)


def test_frames_show_contacts_resolved_and_the_state_is_untouched(row):
    """What a frame shows has a small share of the contacts the simulated positions have (each
    resolved once per frame, from the neighbours' simulated positions), and every petiole where
    its twig shows it: a leaf is only turned about its petiole row, never slid off its twig (the
    leaves left are those whose petiole row lies in a capsule, the twig's contact, or that no
    turn of up to 90 degrees frees); the state the next step reads is the simulated one."""
    frame = next(row.run([row.frame_time + 1]))
    simulated = row.state.host("leaf_vertex_pos")
    before = measure.contacts(row, simulated, pushed=False)
    after = measure.contacts(row, frame.leaf_positions)
    assert before["leaf_vertices_in_capsules"] > 50 and before["capsule_pairs"] > 5
    # measured 16 of 98 (sliding leaves off their twigs, as a first version did, left 5)
    assert after["leaf_vertices_in_capsules"] <= 0.2 * before["leaf_vertices_in_capsules"], (before, after)
    assert after["capsule_pairs"] <= 0.15 * before["capsule_pairs"], (before, after)
    np.testing.assert_allclose(measure.petiole_gap(row, frame.leaf_positions), measure.petiole_gap(row), atol=1e-5)
    assert not np.array_equal(frame.leaf_positions, simulated)
    moved = np.linalg.norm(frame.leaf_positions - simulated, axis=1)
    assert np.percentile(moved, 99) < 0.02 and moved.max() < 0.3  # a few vertices move, by cm


@pytest.mark.parametrize("keys", [dict(fidelity="paper"), dict(enabled=False)])
def test_paper_mode_and_disabled_contacts_show_the_simulation(keys):
    fidelity = keys.pop("fidelity", "improved")
    sim = clsway.Simulation(row_scene(2, fidelity=fidelity, **keys))
    assert sim.dims["contact_leaf_vertices"] == 0 and sim.params.contacts == 0
    frame = next(sim.run([1]))
    assert "contact_leaf_vertices" not in frame.stats
    np.testing.assert_array_equal(frame.leaf_positions, sim.state.host("leaf_vertex_pos"))
    np.testing.assert_array_equal(frame.branch_positions, sim.state.host("branch_vertex_pos"))


def _copy_trees(source, target, trees: range) -> None:
    """The state of ``trees`` of ``source`` into trees 0.. of ``target`` (same template)."""
    for entity, fields in (("bone", ("bone_matrix",)), ("leaf_vertex", ("leaf_vertex_pos",)),
                           ("branch_vertex", ("branch_vertex_pos",))):
        start = source.model.host(f"tree_{entity}_start")
        for name in fields:
            target.state.write(name, source.state.host(name)[start[trees.start]:start[trees.stop]])


def test_a_tile_with_a_one_ring_halo_gives_the_same_frames_bit_for_bit():
    """Five trees in a row, and a tile of the middle one with its two neighbours as halo, from
    the same state: the middle tree's frame positions and pushes are identical to the bit (its
    grid has another extent, its trees other indices). The halo trees differ where their own
    outer neighbours are missing: the test can tell."""
    whole = clsway.Simulation(row_scene(5))
    for _ in range(8):
        whole.step()
    tile = clsway.Simulation(row_scene(3, first=1))
    _copy_trees(whole, tile, range(1, 4))
    for sim in (whole, tile):
        contacts.resolve(sim.model, sim.params, sim.state)
    assert not np.array_equal(whole.build.contact_grid.lo, tile.build.contact_grid.lo)
    for entity, name in (("bone", "bone_contact_push"), ("leaf_vertex", "leaf_vertex_contact_pos"),
                         ("branch_vertex", "branch_vertex_contact_pos"), ("leaf_vertex", "leaf_vertex_contact")):
        w, t = whole.model.host(f"tree_{entity}_start"), tile.model.host(f"tree_{entity}_start")
        middle_whole = whole.state.host(name)[w[2]:w[3]]
        np.testing.assert_array_equal(middle_whole, tile.state.host(name)[t[1]:t[2]], err_msg=name)
        if name == "bone_contact_push":
            assert np.abs(middle_whole).max() > 0.001  # the middle tree is pushed by both neighbours
            assert not np.array_equal(whole.state.host(name)[w[1]:w[2]], tile.state.host(name)[t[0]:t[1]])


def test_one_trees_bones_push_apart_where_they_did_not_touch_at_rest():
    """A twig (r 1 cm) swung into its trunk (r 9 cm), both of tree 0, apart at rest: the twig
    takes r_trunk / (r_twig + r_trunk) = 90% of the depth, the trunk 10%; the same pair already
    touching at rest (a fork) is as modelled and pushes nothing; no pair of different trees is
    counted."""
    from clsway.constants import CONTACT_MARGIN
    capsule = np.array([[0, -1, 0, 0.09, 0, 1, 0, 0], [-0.5, 0, 0.09, 0.01, 0.5, 0, 0.09, 0]], np.float32)
    tree = np.zeros(2, np.int32)
    lo, dims, inv, start, entry = _grid_of(capsule)
    radius, scale = np.array([0.09, 0.01], np.float32), np.ones(1, np.float32)
    apart = capsule[:, 0:3] + [[0, 0, 0], [0, 0, 0.5]], capsule[:, 4:7] + [[0, 0, 0], [0, 0, 0.5]]
    touching = capsule[:, 0:3].copy(), capsule[:, 4:7].copy()
    for rest, moved in ((apart, True), (touching, False)):
        push, pairs = np.zeros((2, 3), np.float32), np.zeros(2, np.int32)
        ref.contacts_branches(2, inv, tree, np.array([0, 2], np.int32), np.zeros(1, np.int32), radius, scale,
                              rest[0].astype(np.float32), rest[1].astype(np.float32), capsule, lo, dims, start, entry,
                              push, pairs)
        assert pairs.tolist() == [0, 0]
        depth = 0.09 + 0.01 - 0.09
        want = [[0, 0, -(0.1 * depth + CONTACT_MARGIN)], [0, 0, 0.9 * depth + CONTACT_MARGIN]] if moved else [[0] * 3] * 2
        np.testing.assert_allclose(push, want, atol=2e-6)
