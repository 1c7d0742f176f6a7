"""Leaves (paper section 2.3, steps 1-3): each leaf's driver vertex (the one with the largest
F = a_vp / R), then the weighted mass-spring model (paper eq. 1) with the driver's force and, in
the improved fidelity, the petiole row's tie to its twig (kernels/leaves.cl)."""
from __future__ import annotations

import math

import numpy as np

from ..constants import LEAF_LANE_VERTICES, LEAF_LANES
from ..fields import Scalar
from ..trees.template import SPRING_BEND

_SUBSTEP = {
    "leaf_dt": Scalar(np.float32, "s", "one leaf substep"),
    "leaf_alpha": Scalar(np.float32, "", "how far through the step the substep ends (the tie's moving target)"),
}
LAUNCH_ARGS = {"leaves_integrate": _SUBSTEP, "leaves_limit": _SUBSTEP}

# Arithmetic floor of leaves_integrate per substep (clsway bench), counted like the lattice's: per
# spring (each evaluated once, from its lower end), r and |r| (9), the rest length (9), k and D
# (4), the spring (9), the damper (9) and its share to both ends (6); per vertex, v and x (12) and
# the sum's start (8). The strain limiter's passes depend on the strain and are not counted
# (leaves_limit is in the same stage: the fraction is a floor's).
SPRING_FLOPS, VERTEX_FLOPS = 46, 20


def flops(model, params) -> dict[str, float]:
    """Floor of the flops of this stage's launches in one step (kernel -> flops)."""
    springs_per_vertex = 0.5 * model.dims["template_springs"] / max(model.dims["template_leaf_vertices"], 1)
    per_substep = model.dims["leaf_vertices"] * (springs_per_vertex * SPRING_FLOPS + VERTEX_FLOPS)
    return {"leaves_integrate": float(params.leaf_substeps * per_substep)}


def vertex_springs(template) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex CSR of a template's leaf springs, each spring seen from both ends (gathers need
    no atomics): start (Nt+1,), other (E,), weight (E,), limited (E,) uint8 (1 for structural and
    shear springs, the triangle edges the strain limiter holds). Rest lengths are not stored: the
    kernels measure them on the world rest pose."""
    pairs = template.spring_pair.astype(np.int64)
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(owner, kind="stable")
    weight = np.tile(template.spring_weight, 2)[order]
    limited = np.tile(template.spring_kind != SPRING_BEND, 2)[order]
    start = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=len(template.leaf_vertex_rest)))]).astype(np.int32)
    return start, other[order].astype(np.int32), weight.astype(np.float32), limited.astype(np.uint8)


def leaves_uniform(template, springs=None) -> bool:
    """Whether every leaf of a template has one topology of at most LEAF_LANE_VERTICES vertices:
    the same vertex count, each vertex the same springs (to the same leaf-local vertices, with the
    same weights and limiter flags) and the same petiole row, so that leaves_integrate can step 8
    consecutive leaves as vector lanes (generated trees: always; an OBJ's leaves, when modelled
    alike). ``springs``: the template's :func:`vertex_springs` when already built."""
    start, other, weight, limited = springs if springs is not None else vertex_springs(template)
    sizes = np.diff(template.leaf_vertex_start)
    if len(sizes) == 0 or np.any(sizes != sizes[0]) or not 0 < sizes[0] <= LEAF_LANE_VERTICES:
        return False
    leaves, n = len(sizes), int(sizes[0])
    per_vertex = np.diff(start).reshape(leaves, n)
    if np.any(per_vertex != per_vertex[0]):
        return False
    first = np.repeat(np.asarray(template.leaf_vertex_start[:-1], np.int64), per_vertex.sum(1))
    local = (other - first).reshape(leaves, -1)
    rows = [local, weight.reshape(leaves, -1), limited.reshape(leaves, -1),
            np.asarray(template.leaf_vertex_petiole).reshape(leaves, n)]
    return all(bool(np.all(r == r[0])) for r in rows)


def _laplacian_peak(template, spring_value: np.ndarray, vertex_value: np.ndarray, chunk: int = 1 << 22) -> float:
    """The largest eigenvalue over a template's leaves of the weighted graph Laplacian of its
    springs (weights ``spring_value``) plus ``vertex_value`` on the diagonal, leaf by leaf (a leaf's
    springs join its own vertices only), leaves of one size in batches of ``chunk`` entries."""
    start = np.asarray(template.leaf_vertex_start, np.int64)
    sizes = np.diff(start)
    pairs = np.asarray(template.spring_pair, np.int64)
    spring_leaf = np.asarray(template.leaf_vertex_leaf)[pairs[:, 0]] if len(pairs) else np.zeros(0, np.int64)
    peak = 0.0
    for n in np.unique(sizes[sizes > 0]):
        leaves = np.flatnonzero(sizes == n)
        for group in np.array_split(leaves, max(1, -(-len(leaves) * int(n) ** 2 // chunk))):
            slot = np.full(len(sizes), -1, np.int64)
            slot[group] = np.arange(len(group))
            L = np.zeros((len(group), n, n))
            verts = start[group][:, None] + np.arange(n)
            L[:, np.arange(n), np.arange(n)] = vertex_value[verts]
            mine = np.flatnonzero(slot[spring_leaf] >= 0)
            g = slot[spring_leaf[mine]]
            a, b = pairs[mine, 0] - start[group][g], pairs[mine, 1] - start[group][g]
            c = spring_value[mine]
            np.add.at(L, (g, a, a), c)
            np.add.at(L, (g, b, b), c)
            np.add.at(L, (g, a, b), -c)
            np.add.at(L, (g, b, a), -c)
            peak = max(peak, float(np.linalg.eigvalsh(L).max(initial=0.0)))
    return peak


def leaf_substeps(template, spec, dt: float) -> int:
    """Leaf substeps that keep every leaf spring, damper and tie stable with a margin of two:
    omega_max * dt_leaf <= 1 and c_max * dt_leaf <= 1 (semi-implicit Euler is stable to 2 in both).
    omega_max^2 and c_max are the largest eigenvalues of each leaf's weighted graph Laplacian of
    the spring constants k (the dampers' D), the tie on the diagonal of the petiole rows: they bound
    the stiffness matrix in 3-D at any deformation (a spring's k u u^T <= k I, and a stretched or
    squashed spring is softer across its length than along it). Tighter than summing each vertex's
    springs (Gershgorin, twice as high for a grid leaf): 2 substeps, not 3, for the paper's leaves
    at 96 steps a second."""
    w = np.asarray(template.spring_weight, np.float64)
    k = spec.stiffness * (spec.k_tip + (spec.k_petiole - spec.k_tip) * w)
    d = spec.damping * (spec.d_tip + (spec.d_petiole - spec.d_tip) * w)
    petiole = np.asarray(template.leaf_vertex_petiole, np.float64)
    omega = math.sqrt(_laplacian_peak(template, k, spec.tie * spec.stiffness * spec.k_petiole * petiole))
    c = _laplacian_peak(template, d, spec.damping * spec.d_petiole * petiole)
    return max(1, math.ceil(omega * dt), math.ceil(c * dt))


def drive(model, params, state) -> None:
    """Steps 1-2: per leaf, the vertex with the largest |a_vp h / R| and its force."""
    model.backend.launch("leaves", "leaves_drive", model.dims["leaves"], params, model, state)


def integrate(model, params, state) -> None:
    """Step 3, in ``params.leaf_substeps`` substeps: springs, the driver's force, the petiole tie;
    after each, the strain limiter and the petiole clamp (improved fidelity)."""
    n = params.leaf_substeps
    for k in range(n):
        substep = dict(leaf_dt=params.dt / n, leaf_alpha=(k + 1) / n)
        model.backend.launch("leaves", "leaves_integrate", model.dims["leaves"], params, model, state,
                             items=-(-model.dims["leaves"] // LEAF_LANES), whole=True, **substep)
        if params.leaf_strain_limit > 0 or params.leaf_petiole_slack >= 0:
            limit(model, params, state, **substep)


def limit(model, params, state, leaf_dt: float, leaf_alpha: float) -> None:
    """Per leaf: the petiole row within its slack of the twig, the triangle edges within the
    strain limit of their rest lengths (position-based; velocities follow the moves)."""
    model.backend.launch("leaves", "leaves_limit", model.dims["leaves"], params, model, state, leaf_dt=leaf_dt,
                         leaf_alpha=leaf_alpha, items=-(-model.dims["leaves"] // LEAF_LANES), whole=True)


def carry(model, params, state) -> None:
    """Every leaf where its twig carries its rest shape, at rest."""
    model.backend.launch("leaves", "leaves_carry", model.dims["leaf_vertices"], params, model, state)
