"""What a viewer sees of the leaves, measured on a running simulation: edge strain, the gap
between petiole and twig, and flutter (bend and twist about the petiole). The benchmarks and the
tests read the same definitions."""
from __future__ import annotations

import copy
import itertools
import time

import numpy as np

from .indexing import start_offsets


def triangle_edges(topology) -> np.ndarray:
    """(E,2) int: every edge of the leaf triangles, once."""
    t = topology.leaf_triangles.astype(np.int64)
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def edge_strain(topology, positions, edges=None) -> np.ndarray:
    """|L/L0 - 1| of every leaf triangle edge (E,)."""
    edges = triangle_edges(topology) if edges is None else edges
    rest = topology.leaf_rest_positions.astype(np.float64)
    p = np.asarray(positions, np.float64)
    L0 = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    return np.abs(np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1) / L0 - 1)


def _leaf_bones(sim) -> np.ndarray:
    """(N,) forest index of the bone each leaf vertex's leaf grows on."""
    m = sim.model
    tree, leaf_of = m.host("leaf_vertex_tree"), sim.topology.leaf_vertex_leaf
    tl = m.host("tree_template_leaf_start")[tree] + leaf_of - m.host("tree_leaf_start")[tree]
    return m.host("tree_bone_start")[tree] + m.host("template_leaf_bone")[tl]


def carried_rest(sim, vertices: np.ndarray) -> np.ndarray:
    """Where each twig's bone now carries the rest position of the given leaf vertices (n,3)."""
    M = sim.state.host("bone_matrix").reshape(-1, 3, 4)[_leaf_bones(sim)[vertices]]
    rest = sim.model.host("leaf_vertex_rest")[vertices].astype(np.float64)
    return np.einsum("nij,nj->ni", M[:, :, :3], rest) + M[:, :, 3]


def petiole_gap(sim, positions=None) -> np.ndarray:
    """(n,) m: how far each petiole-row vertex is, now, from where its twig's bone carries its
    rest position (the point the improved fidelity ties it to). ``positions``: a frame's leaf
    vertices (what it shows: with contacts on, the twig is shown moved by its bone's push too);
    default: the simulated ones."""
    petiole = np.flatnonzero(sim.topology.leaf_vertex_petiole == 1)
    carried = carried_rest(sim, petiole)
    if positions is None:
        positions = sim.state.host("leaf_vertex_pos")
    elif sim.params.contacts:
        carried += sim.state.host("bone_contact_push")[_leaf_bones(sim)[petiole]]
    return np.linalg.norm(np.asarray(positions)[petiole] - carried, axis=1)


def leaf_frames(sim) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per leaf: the petiole row's vertices (L,nu), the tip row's (L,nu) and a middle row's (L,nu)
    (grid leaves: rows of nu vertices, row 0 at the petiole)."""
    topo = sim.topology
    leaf = topo.leaf_vertex_leaf
    start = np.concatenate([[0], np.flatnonzero(np.diff(leaf)) + 1, [len(leaf)]])
    nu = int(topo.leaf_vertex_petiole[start[0]:start[1]].sum())
    sizes = np.diff(start)
    if nu < 2 or np.any(sizes % nu) or np.any(sizes // nu < 2):
        raise ValueError("flutter is measured on grid leaves (rows of equal length, the petiole row first)")
    rows = sizes // nu
    cols = np.arange(nu)
    petiole = start[:-1, None] + cols
    tip = start[:-1, None] + (rows - 1)[:, None] * nu + cols
    middle = start[:-1, None] + (rows // 2)[:, None] * nu + cols
    return petiole, middle, tip


def flutter_angles(sim, positions, rows=None) -> tuple[np.ndarray, np.ndarray]:
    """(bend, twist) (L,) radians of every leaf about its petiole, against its rest shape carried
    by its twig: bend = the angle between the petiole-to-tip axis now and at rest; twist = the
    turn of the leaf's across direction about that axis."""
    petiole, middle, tip = leaf_frames(sim) if rows is None else rows
    p = np.asarray(positions, np.float64)
    axis = p[tip].mean(1) - p[petiole].mean(1)
    across = p[middle[:, -1]] - p[middle[:, 0]]
    rest_axis = carried_rest(sim, tip.ravel()).reshape(*tip.shape, 3).mean(1) - \
        carried_rest(sim, petiole.ravel()).reshape(*petiole.shape, 3).mean(1)
    rest_across = carried_rest(sim, middle[:, -1]) - carried_rest(sim, middle[:, 0])
    unit = lambda v: v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    a, a0 = unit(axis), unit(rest_axis)
    bend = np.arccos(np.clip(np.einsum("ij,ij->i", a, a0), -1, 1))
    flat = lambda v: unit(v - np.einsum("ij,ij->i", v, a)[:, None] * a)
    twist = np.arccos(np.clip(np.einsum("ij,ij->i", flat(across), flat(rest_across)), -1, 1))
    return bend, twist


def contacts(sim, leaf_positions, chunk: int = 500_000, pushed: bool = True) -> dict[str, int]:
    """Contacts on what a frame shows, in either fidelity: leaf vertices inside a branch capsule
    (of another tree, or of their own but for the bone they grow on, its parent and children, and
    the capsules that hold them at rest) and intersecting capsule pairs of different trees. The capsules are the bones'
    as skinned now, moved by their contact pushes where contacts are on (``pushed=False``: as
    simulated, to count the contacts of the simulated positions). Runs the NumPy reference of
    kernels/contacts.cl on the host (in chunks of leaf vertices)."""
    from .reference import contacts as ref
    from .stages.contacts import plan_grid

    m, s, b = sim.model, sim.state, sim.build
    host = {name: m.host(name) for name in (
        "bone_tree", "tree_bone_start", "tree_template_bone_start", "template_bone_radius", "tree_scale",
        "bone_rest_head", "bone_rest_tail", "leaf_vertex_rest", "template_bone_parent")}
    bones = len(host["bone_tree"])
    capsule = np.zeros((bones, 8), np.float32)
    ref.contacts_capsules(bones, host["bone_tree"], host["tree_bone_start"], host["tree_template_bone_start"],
                          host["template_bone_radius"], host["tree_scale"], host["bone_rest_head"],
                          host["bone_rest_tail"], s.host("bone_matrix"), capsule)
    if sim.params.contacts and pushed:
        offset = s.host("bone_contact_push")
        capsule[:, 0:3] += offset
        capsule[:, 4:7] += offset
    head, tail = capsule[:, 0:3], capsule[:, 4:7]
    grid = b.contact_grid or plan_grid(*b.tree_box, np.linalg.norm(tail - head, axis=1), capsule[:, 3])
    lo, dims, inv = grid.lo, grid.dims, np.float32(1.0 / grid.edge)
    count = np.zeros(grid.cell_count, np.int32)
    ref.contacts_count(bones, inv, capsule, lo, dims, count)
    start = start_offsets(count)
    entry = np.zeros(int(start[-1]), np.int32)
    ref.contacts_scatter(bones, inv, len(entry), capsule, lo, dims, start, count, entry)
    push, pairs = np.zeros((bones, 3), np.float32), np.zeros(bones, np.int32)
    ref.contacts_branches(bones, inv, host["bone_tree"], host["tree_bone_start"], host["tree_template_bone_start"],
                          host["template_bone_radius"], host["tree_scale"], host["bone_rest_head"], host["bone_rest_tail"],
                          capsule, lo, dims, start, entry, push, pairs)
    positions = np.asarray(leaf_positions, np.float32)
    tree, own, rest = m.host("leaf_vertex_tree"), _leaf_bones(sim), host["leaf_vertex_rest"]
    rules = (host["tree_bone_start"], host["tree_template_bone_start"], host["template_bone_parent"], host["bone_tree"],
             host["template_bone_radius"], host["tree_scale"], host["bone_rest_head"], host["bone_rest_tail"], capsule, lo,
             dims, start, entry)
    inside = 0
    for first in range(0, len(positions), chunk):
        part = slice(first, first + chunk)
        depth, _, _ = ref.leaf_vertex_deepest(positions[part], rest[part], tree[part], own[part], inv, *rules)
        inside += int(np.count_nonzero(depth > 0))
    return {"leaf_vertices_in_capsules": inside, "capsule_pairs": int(pairs.sum())}


START_GUSTS = (0.0, 0.25, 0.9)    # wind.gust: none, the default, its bound
START_SPEEDS = (2.0, 6.0, 12.0)   # wind.speed, m/s


def start_variants(scene, corners: bool = False):
    """``(label, scene)`` for the start's keys crossed (bench/stability.py, tests/test_start.py):
    ``time.wind_in`` 0 and the scene's own, ``lattice.settle_iterations`` 0 and the scene's own, and
    where the scene has a wind every wind's ``gust`` x ``speed`` of START_GUSTS x START_SPEEDS; with
    ``corners``, no wind-in and the wind at its weakest and strongest only."""
    winds = [(gust, speed) for gust in START_GUSTS for speed in START_SPEEDS] if scene.wind else [(None, None)]
    wind_ins = sorted({0.0, scene.time.wind_in}) if scene.wind else [scene.time.wind_in]
    if corners and scene.wind:
        winds, wind_ins = [(START_GUSTS[0], START_SPEEDS[0]), (START_GUSTS[-1], START_SPEEDS[-1])], [0.0]
    for wind_in, settle, (gust, speed) in itertools.product(wind_ins, sorted({0, scene.lattice.settle_iterations}), winds):
        s = copy.deepcopy(scene)
        s.time.wind_in, s.lattice.settle_iterations = wind_in, settle
        for w in s.wind:
            w.gust, w.speed = gust, speed
        yield {"wind_in": wind_in, "settle_iterations": settle, "gust": gust, "speed": speed}, s.validate()


def start_stability(scene, frames: int = 96, trees=None, device=None) -> dict:
    """Simulate ``frames`` frames of ``scene`` (only ``trees``, forest indices, where given) from
    its start, as ``clsway simulate`` would, and report what a start that runs away trips: the
    watchdog's error (``tripped``: its message, else None), the largest leaf edge strain p99 over the
    frames and the frame it came at, the fastest voxel particle and leaf vertex, and the seconds."""
    from .errors import SimulationError
    from .sim import Simulation
    started = time.perf_counter()
    sim = Simulation(scene, device=device, trees=None if trees is None else np.asarray(trees, np.int32))
    edges = triangle_edges(sim.topology)
    out = {"trees": int(sim.topology.tree_count), "frames": 0, "tripped": None, "strain_p99": 0.0, "strain_frame": None,
           "max_speed_lattice": 0.0, "max_speed_leaves": 0.0}
    try:
        for frame in sim.run(range(1, frames + 1)):
            p99 = float(np.percentile(edge_strain(sim.topology, frame.leaf_positions, edges), 99))
            if p99 > out["strain_p99"]:
                out["strain_p99"], out["strain_frame"] = p99, frame.index
            for stage in ("lattice", "leaves"):
                out[f"max_speed_{stage}"] = max(out[f"max_speed_{stage}"], float(frame.stats[f"max_speed_{stage}"]))
            out["frames"] += 1
    except SimulationError as exc:
        out["tripped"] = str(exc)
    out["seconds"] = round(time.perf_counter() - started, 1)
    return out
