"""Import a user's tree mesh (Wavefront OBJ) as a TreeTemplate.

The method's one hard requirement is that leaf and branch faces can be told apart (paper §2.1):
a face is a leaf when its material (``usemtl``) or group (``g``/``o``) name contains one of
``leaf_names``; every other face is branch. Then:

* each connected patch of leaf faces is one leaf; its petiole vertex is the one nearest the
  skeleton, and vertex weights fall linearly with distance from it (1 at the petiole, 0 at
  the far tip); springs are the mesh edges (structural), quad diagonals (shear) and
  vertex pairs two edges apart along a nearly straight line (bend);
* the skeleton is extracted from the branch mesh by level sets of the geodesic distance from
  the trunk base over a voxelisation of the branch vertices (after Lazarus & Verroust's
  level-set diagrams): each connected piece of a distance band is a joint, and a bone joins it
  to the joint of the band below that it touches. Each branch vertex is skinned to the bone of
  its piece.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import SceneError
from .template import SPRING_BEND, SPRING_SHEAR, SPRING_STRUCTURAL, TreeTemplate
from ..indexing import start_offsets


class ObjError(SceneError):
    """An OBJ that cannot be used as a tree (bad input: exit status 2); the message names the file
    and the problem."""


def parse_obj(path: Path):
    """Vertices (V,3) and faces as (vertex index list, material, group)."""
    vertices, faces = [], []
    material, group = "", ""
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError as exc:
        raise ObjError(f"{path}: cannot read: {exc}") from None
    for number, line in enumerate(lines, 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        tag = parts[0]
        try:
            if tag == "v":
                vertices.append([float(x) for x in parts[1:4]])
                if len(vertices[-1]) != 3:
                    raise ValueError("needs 3 coordinates")
            elif tag == "f":
                idx = []
                for token in parts[1:]:
                    i = int(token.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(vertices) + i)
                if len(idx) < 3:
                    raise ValueError("a face needs at least 3 vertices")
                faces.append((idx, material, group))
            elif tag == "usemtl":
                material = " ".join(parts[1:])
            elif tag in ("g", "o"):
                group = " ".join(parts[1:])
        except ValueError as exc:
            raise ObjError(f"{path}:{number}: cannot parse {line.strip()!r}: {exc}") from None
    if not vertices or not faces:
        raise ObjError(f"{path}: no {'vertices' if not vertices else 'faces'}")
    v = np.asarray(vertices, np.float64)
    if not np.all(np.isfinite(v)):
        raise ObjError(f"{path}: a vertex coordinate is not finite")
    for idx, _, _ in faces:
        if min(idx) < 0 or max(idx) >= len(v):
            raise ObjError(f"{path}: a face refers to vertex {max(idx) + 1}, but there are {len(v)}")
    return v, faces


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    """Connected-component label (smallest member) per node, by min-label propagation."""
    labels = np.arange(n)
    if len(edges) == 0:
        return labels
    a, b = edges[:, 0], edges[:, 1]
    while True:
        m = np.minimum(labels[a], labels[b])
        new = labels.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        new = new[new]
        if np.array_equal(new, labels):
            return labels
        labels = new


def _face_edges(faces) -> np.ndarray:
    edges = [(f[i], f[(i + 1) % len(f)]) for f in faces for i in range(len(f))]
    e = np.sort(np.asarray(edges, np.int64), axis=1)
    return np.unique(e, axis=0)


def _skeleton(points: np.ndarray, cell: float):
    """Bones from the branch vertices: returns head (B,3), tail (B,3), parent (B,), vertex bone (V,)."""
    from ..lattice import neighbor_table

    lo = points.min(0)
    ijk = np.floor((points - lo) / cell).astype(np.int64)
    cells, vertex_cell = np.unique(ijk, axis=0, return_inverse=True)
    vertex_cell = vertex_cell.ravel()
    dims = cells.max(0) + 1
    index = -np.ones(dims, np.int64)
    index[tuple(cells.T)] = np.arange(len(cells))
    nbr = neighbor_table(cells, index).astype(np.int64)  # (C,26)
    centre = (cells + 0.5) * cell + lo
    # Root: the lowest cell nearest the mean x,z of the lowest cells (the trunk base).
    low = np.flatnonzero(cells[:, 1] == cells[:, 1].min())
    root = int(low[np.argmin(np.linalg.norm(centre[low][:, [0, 2]] - centre[low][:, [0, 2]].mean(0), axis=1))])
    dist = -np.ones(len(cells), np.int64)
    parent_cell = -np.ones(len(cells), np.int64)
    dist[root] = 0
    frontier = np.array([root])
    while True:
        while len(frontier):  # breadth-first over the cell graph, one level at a time
            cand = nbr[frontier]
            src = np.repeat(frontier, cand.shape[1])
            cand = cand.ravel()
            ok = cand >= 0
            cand, src = cand[ok], src[ok]
            fresh = dist[cand] < 0
            cand, first = np.unique(cand[fresh], return_index=True)
            dist[cand] = dist[frontier[0]] + 1
            parent_cell[cand] = src[fresh][first]
            frontier = cand
        unreached = np.flatnonzero(dist < 0)
        if not len(unreached):
            break
        # A separately modelled piece: bridge its lowest cell to the nearest reached cell.
        a = int(unreached[np.argmin(cells[unreached, 1])])
        reached = np.flatnonzero(dist >= 0)
        b = int(reached[np.argmin(np.linalg.norm(centre[reached] - centre[a], axis=1))])
        dist[a] = dist[b] + 1
        parent_cell[a] = b
        frontier = np.array([a])
    band = dist // 2
    # Pieces of each band: components over neighbour links within the band.
    c_idx = np.repeat(np.arange(len(cells)), nbr.shape[1])
    n_idx = nbr.ravel()
    same = (n_idx > c_idx) & (band[np.maximum(n_idx, 0)] == band[c_idx])
    piece = _components(len(cells), np.stack([c_idx[same], n_idx[same]], 1))
    pieces, cell_node = np.unique(piece, return_inverse=True)
    cell_node = cell_node.ravel()
    N = len(pieces)
    node_pos = np.zeros((N, 3))
    np.add.at(node_pos, cell_node, centre)
    node_pos /= np.bincount(cell_node, minlength=N)[:, None]
    # A piece's parent: the piece of the band below holding its first cell's BFS parent.
    node_parent = -np.ones(N, np.int64)
    first_cell = np.full(N, -1)
    by_dist = np.argsort(dist, kind="stable")
    seen_node, first = np.unique(cell_node[by_dist], return_index=True)
    first_cell[seen_node] = by_dist[first]
    has = parent_cell[first_cell] >= 0
    node_parent[has] = cell_node[parent_cell[first_cell[has]]]
    root_node = cell_node[root]
    # Parents first: a parent's first cell is always nearer the root than its child's.
    order = np.lexsort((np.arange(N), dist[first_cell]))
    if order[0] != root_node:
        raise ObjError("the skeleton's root is not the trunk base")
    bone_of_node = np.empty(N, np.int64)
    bone_of_node[order] = np.arange(N)
    tails = node_pos[order]
    heads = np.where((node_parent[order] >= 0)[:, None], node_pos[np.maximum(node_parent[order], 0)], 0.0)
    heads[0] = [node_pos[root_node][0], points[:, 1].min(), node_pos[root_node][2]]
    parents = np.where(node_parent[order] >= 0, bone_of_node[np.maximum(node_parent[order], 0)], -1).astype(np.int32)
    return heads, tails, parents, bone_of_node[cell_node[vertex_cell]]


def _leaf_springs(faces_local: list[list[int]], p: np.ndarray):
    edges = _face_edges(faces_local)
    pairs = [tuple(e) for e in edges]
    kinds = [SPRING_STRUCTURAL] * len(pairs)
    seen = set(pairs)
    for f in faces_local:
        if len(f) == 4:
            for a, b in ((f[0], f[2]), (f[1], f[3])):
                key = (min(a, b), max(a, b))
                if key not in seen:
                    seen.add(key); pairs.append(key); kinds.append(SPRING_SHEAR)
    # Bend: a-b-c two edges apart along a nearly straight line.
    both = np.concatenate([edges, edges[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    starts = np.searchsorted(both[:, 0], np.arange(len(p) + 1))
    degree = np.diff(starts)
    adj = -np.ones((len(p), max(int(degree.max()), 1)), np.int64)
    col = np.arange(len(both)) - starts[both[:, 0]]
    adj[both[:, 0], col] = both[:, 1]
    for k in range(adj.shape[1]):
        for m in range(k + 1, adj.shape[1]):
            b = np.flatnonzero((adj[:, k] >= 0) & (adj[:, m] >= 0))
            a, c = adj[b, k], adj[b, m]
            u, w = p[a] - p[b], p[c] - p[b]
            cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1) + 1e-30)
            for x, y in zip(np.minimum(a, c)[cos < -0.85], np.maximum(a, c)[cos < -0.85]):
                key = (int(x), int(y))
                if key not in seen:
                    seen.add(key); pairs.append(key); kinds.append(SPRING_BEND)
    return np.array(pairs, np.int64), np.array(kinds, np.int8)


def load_obj(path, leaf_names=("leaf", "leaves", "foliage", "needle"), name: str | None = None) -> TreeTemplate:
    path = Path(path)
    v, faces = parse_obj(path)
    names = {m for _, m, _ in faces if m} | {g for _, _, g in faces if g}
    if not names:
        raise ObjError(f"{path}: faces have neither material (usemtl) nor group (g/o) names, so leaves "
                       f"cannot be told from branches; name the leaf faces' material or group e.g. 'leaf'")
    patterns = [n.lower() for n in leaf_names]
    is_leaf = [any(pat in m.lower() or pat in g.lower() for pat in patterns) for _, m, g in faces]
    if not any(is_leaf):
        raise ObjError(f"{path}: no leaf faces: no material or group name contains any of {list(leaf_names)} "
                       f"(names found: {sorted(names)})")
    if all(is_leaf):
        raise ObjError(f"{path}: no branch faces: every face's material or group name matches {list(leaf_names)}")
    leaf_faces = [f for (f, _, _), leaf in zip(faces, is_leaf) if leaf]
    branch_faces = [f for (f, _, _), leaf in zip(faces, is_leaf) if not leaf]

    # Branches ---------------------------------------------------------------------------
    b_ids = np.unique(np.concatenate([np.asarray(f) for f in branch_faces]))
    b_map = -np.ones(len(v), np.int64)
    b_map[b_ids] = np.arange(len(b_ids))
    b_pos = v[b_ids]
    extent = np.ptp(np.concatenate([v[b_ids], v]), axis=0).max()
    cell = max(extent / 80.0, 1e-6)
    head, tail, parent, vertex_bone = _skeleton(b_pos, cell)
    b_tris = np.array([(b_map[f[0]], b_map[f[i]], b_map[f[i + 1]]) for f in branch_faces for i in range(1, len(f) - 1)], np.int32)

    # Leaves -----------------------------------------------------------------------------
    l_ids = np.unique(np.concatenate([np.asarray(f) for f in leaf_faces]))
    l_map = -np.ones(len(v), np.int64)
    l_map[l_ids] = np.arange(len(l_ids))
    local_faces = [[int(l_map[i]) for i in f] for f in leaf_faces]
    label = _components(len(l_ids), _face_edges(local_faces))
    leaves, leaf_of_vertex = np.unique(label, return_inverse=True)
    leaf_of_vertex = leaf_of_vertex.ravel()
    order = np.argsort(leaf_of_vertex, kind="stable")  # vertices grouped by leaf
    new_index = np.empty(len(order), np.int64)
    new_index[order] = np.arange(len(order))
    l_pos = v[l_ids][order]
    leaf_vertex_start = start_offsets(np.bincount(leaf_of_vertex, minlength=len(leaves)))
    faces_new = [[int(new_index[i]) for i in f] for f in local_faces]
    pairs, kinds = _leaf_springs(faces_new, l_pos)
    weight = np.zeros(len(l_pos))
    petiole = np.zeros(len(l_pos), np.uint8)
    leaf_bone = np.zeros(len(leaves), np.int32)
    seg = tail - head
    for leaf in range(len(leaves)):
        a, b = leaf_vertex_start[leaf], leaf_vertex_start[leaf + 1]
        p = l_pos[a:b]
        s = np.clip(np.einsum("bk,bk->b", p.mean(0) - head, seg) / np.maximum(np.einsum("bk,bk->b", seg, seg), 1e-30), 0, 1)
        bone = int(np.argmin(np.linalg.norm(head + seg * s[:, None] - p.mean(0), axis=1)))
        t = np.clip(((p - head[bone]) @ seg[bone]) / max(seg[bone] @ seg[bone], 1e-30), 0, 1)
        closest = head[bone] + np.outer(t, seg[bone])
        pet = int(np.argmin(np.linalg.norm(p - closest, axis=1)))
        d = np.linalg.norm(p - p[pet], axis=1)
        dmax = max(d.max(), 1e-30)
        weight[a:b] = 1.0 - d / dmax
        petiole[a:b] = d <= 0.2 * dmax
        leaf_bone[leaf] = bone
    l_tris = np.array([(f[0], f[i], f[i + 1]) for f in faces_new for i in range(1, len(f) - 1)], np.int32)
    template = TreeTemplate(
        name=name or path.stem,
        branch_vertex_rest=b_pos.astype(np.float32), branch_triangles=b_tris, branch_polygon_count=len(branch_faces),
        branch_vertex_bones=np.repeat(vertex_bone[:, None], 4, 1).astype(np.int32),
        branch_vertex_weights=np.tile(np.array([1, 0, 0, 0], np.float32), (len(b_pos), 1)),
        bone_head=head.astype(np.float32), bone_tail=tail.astype(np.float32), bone_parent=parent,
        leaf_vertex_rest=l_pos.astype(np.float32), leaf_vertex_start=leaf_vertex_start,
        leaf_vertex_weight=weight.astype(np.float32), leaf_vertex_petiole=petiole,
        leaf_triangles=l_tris, leaf_polygon_count=len(leaf_faces), leaf_bone=leaf_bone,
        spring_pair=pairs.astype(np.int32),
        spring_weight=(0.5 * (weight[pairs[:, 0]] + weight[pairs[:, 1]])).astype(np.float32),
        spring_kind=kinds,
    )
    try:
        template.check()
    except ValueError as exc:
        raise ObjError(f"{path}: {exc}") from None
    return template


def save_obj(template: TreeTemplate, path, leaf_material: str = "leaf", branch_material: str = "bark") -> None:
    """Write a template as OBJ (quads where the generator made quads), leaves and branches under
    their own ``usemtl`` so that :func:`load_obj` and DCC tools can tell them apart."""
    from ..atomic import atomic_write_bytes

    out = [f"# clsway tree template {template.name}"]
    out += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in template.branch_vertex_rest]
    out += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in template.leaf_vertex_rest]
    nb = len(template.branch_vertex_rest)
    out.append(f"g branches\nusemtl {branch_material}")
    out += _face_lines(template.branch_triangles, 1)
    out.append(f"g leaves\nusemtl {leaf_material}")
    out += _face_lines(template.leaf_triangles, nb + 1)
    atomic_write_bytes(Path(path), ("\n".join(out) + "\n").encode())


def _face_lines(tris: np.ndarray, base: int) -> list[str]:
    """Faces as modelled: the generator's triangle pairs (a,b,d),(a,d,c) are one quad a,b,d,c."""
    if len(tris) % 2 == 0 and len(tris):
        t0, t1 = tris[0::2], tris[1::2]
        if np.all(t0[:, 0] == t1[:, 0]) and np.all(t0[:, 2] == t1[:, 1]):
            quads = np.column_stack([t0, t1[:, 2]]) + base
            return [f"f {a} {b} {c} {d}" for a, b, c, d in quads]
    return [f"f {a} {b} {c}" for a, b, c in tris + base]
