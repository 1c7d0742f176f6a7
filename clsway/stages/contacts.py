"""Contacts (improved fidelity): leaves kept out of branches, branches of neighbouring trees
kept apart, once per frame on what the frame shows, never fed back into the dynamics
(kernels/contacts.cl; docs/method.md, "Contacts")."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .collide import scan_layout

LAUNCH_ARGS: dict = {}
# collide's scan kernels, bound to the contact grid's fields
SCAN_BINDINGS = {"cell_count": "contact_cell_count", "scan_block_sum": "contact_scan_sum", "cell_start": "contact_cell_start"}


def bone_radius(template) -> np.ndarray:
    """(bones,) float32 capsule radius of each template bone (template frame, m): the median
    distance from the bone's axis of the branch vertices it mainly skins (0 for a bone with none)."""
    head, tail = template.bone_head.astype(np.float64), template.bone_tail.astype(np.float64)
    main = template.branch_vertex_bones[:, 0]
    a, d = head[main], tail[main] - head[main]
    p = template.branch_vertex_rest.astype(np.float64)
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-30)
    s = np.clip(np.einsum("ij,ij->i", p - a, d) / dd, 0.0, 1.0)
    distance = np.linalg.norm(p - (a + s[:, None] * d), axis=1)
    out = np.zeros(len(head))
    order = np.argsort(main, kind="stable")
    bones, starts = np.unique(main[order], return_index=True)
    for bone, group in zip(bones, np.split(distance[order], starts[1:])):
        out[bone] = np.median(group)
    return out.astype(np.float32)


@dataclass(frozen=True)
class ContactGrid:
    """The forest-wide grid the capsules are sorted into: world-aligned cells of ``edge``
    metres, from ``lo`` (a multiple of the edge), ``dims`` cells; ``capacity`` bounds the
    (capsule, cell) entries for any pose of bones that keep their lengths."""
    lo: np.ndarray
    dims: np.ndarray
    edge: float
    capacity: int

    @property
    def cell_count(self) -> int:
        return int(np.prod(self.dims))

    @property
    def scan_block_size(self) -> int:
        return scan_layout(self.cell_count)[0]

    @property
    def scan_blocks(self) -> int:
        return scan_layout(self.cell_count)[1]


def plan_grid(box_lo: np.ndarray, box_hi: np.ndarray, bone_length: np.ndarray, bone_radius: np.ndarray,
              edge: float | None = None, margin: float = 2.0) -> ContactGrid:
    """A grid over the trees' boxes (T,3) plus ``margin`` metres; points beyond it fall into its
    border cells (slower there, never wrong). ``bone_length``, ``bone_radius``: every bone's, in
    world metres. The default edge holds 90% of the capsules within 2 cells a side."""
    reach = bone_length + 2.0 * bone_radius
    if edge is None:
        edge = max(0.1, float(np.percentile(reach, 90))) if len(reach) else 1.0
    lo = np.floor((np.min(box_lo, axis=0) - margin) / edge) * edge
    dims = np.maximum(1, np.ceil((np.max(box_hi, axis=0) + margin - lo) / edge)).astype(np.int32)
    # along an axis a box of extent <= reach covers at most floor(reach / edge) + 2 cells (+1 for rounding)
    per_axis = np.minimum(np.floor(reach / edge * (1 + 1e-5)) + 3, dims.max())
    capacity = int(np.sum(per_axis ** 3)) + 1
    return ContactGrid(lo.astype(np.float32), dims, float(edge), capacity)


def capsules(model, params, state) -> None:
    """Every bone as a capsule: its rest axis moved by its SSD transform."""
    model.backend.launch("contacts", "contacts_capsules", model.dims["contact_bones"], params, model, state)


def bin_capsules(model, params, state) -> int:
    """The counting sort of the capsules into the grid's cells (collide's scan in between);
    returns the entries it needed. Raises RuntimeError where they overflow the grid's capacity
    (which cannot happen while bones keep their lengths)."""
    backend, bones = model.backend, model.dims["contact_bones"]
    backend.launch("contacts", "contacts_count", bones, params, model, state)
    sizes = dict(cell_total=params.contact_cell_total, scan_block_size=params.contact_scan_block_size)
    blocks = model.dims["contact_scan_blocks"]
    backend.launch("collide", "collide_scan_blocks", blocks, params, model, state, **sizes,
                   cell_count=SCAN_BINDINGS["cell_count"], scan_block_sum=SCAN_BINDINGS["scan_block_sum"])
    backend.launch("collide", "collide_scan_cells", blocks, params, model, state, **sizes, **SCAN_BINDINGS)
    backend.launch("contacts", "contacts_scatter", bones, params, model, state)
    entries = int(state.host_rows("contact_cell_start", model.dims["contact_cells"], 1)[0])
    if entries > params.contact_entry_capacity:
        raise RuntimeError(f"contact grid: {entries} entries, capacity {params.contact_entry_capacity}")
    return entries


def branches(model, params, state) -> None:
    """Per bone: the summed pushes (half the depth each) of its intersections with other trees' capsules."""
    model.backend.launch("contacts", "contacts_branches", model.dims["contact_bones"], params, model, state)


def shift(model, params, state) -> None:
    """Per bone: its capsule moved by its push (the branches as the frame shows them)."""
    model.backend.launch("contacts", "contacts_shift", model.dims["contact_bones"], params, model, state)


def leaves(model, params, state) -> None:
    """Per leaf, as a whole: moved with its bone's push, then turned about its petiole row out of
    the (pushed) capsules its vertices lie in."""
    model.backend.launch("contacts", "contacts_leaves", model.dims["leaves"], params, model, state)


def skin(model, params, state) -> None:
    """Per branch vertex: its bones' pushes, blended by its skin weights."""
    model.backend.launch("contacts", "contacts_skin", model.dims["contact_branch_vertices"], params, model, state)


def resolve(model, params, state, leaf_vertex_rows=None, bone_rows=None) -> dict[str, int]:
    """The frame's contacts: leaf_vertex_contact_pos and branch_vertex_contact_pos are what the
    frame shows; returns the contacts found: intersecting capsule pairs of different trees as
    simulated, and leaf vertices in a capsule once each leaf is moved with its twig's push and
    the capsules with theirs (before the leaves are turned out); counted over the given rows
    only (a tile's own trees: its halo's contacts are its neighbour tiles' to count), else all."""
    capsules(model, params, state)
    bin_capsules(model, params, state)
    branches(model, params, state)
    shift(model, params, state)
    # Binned again as pushed: a twig pushed out of its own trunk moves by centimetres, and a leaf
    # vertex looks in its own cell only. (On four touching_crowns frames it changed no count; it
    # is there for the push that crosses a cell face.)
    bin_capsules(model, params, state)
    leaves(model, params, state)
    skin(model, params, state)
    rows = lambda a, r: a if r is None else a[r]
    return {"contact_leaf_vertices": int(rows(state.host("leaf_vertex_contact"), leaf_vertex_rows).sum()),
            "contact_capsule_pairs": int(rows(state.host("bone_contact_pairs"), bone_rows).sum())}
