"""Leaves (paper section 2.3, steps 1-3): each leaf's driver vertex (the one with the largest
F = a_vp / R), then the weighted mass-spring model (paper eq. 1) with the driver's force and, in
the improved fidelity, the petiole row's tie to its twig (kernels/leaves.cl)."""
from __future__ import annotations

import math

import numpy as np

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


def leaf_substeps(template, spec, dt: float, springs=None) -> int:
    """Leaf substeps that keep every leaf spring, damper and tie stable: omega_max * dt_leaf <= 1
    (Gershgorin bound on the stiffness: twice a vertex's summed k) and summed D * dt_leaf <= 0.5.
    ``springs``: the template's :func:`vertex_springs` when already built."""
    start, _, weight, _ = springs if springs is not None else vertex_springs(template)
    k = spec.stiffness * (spec.k_tip + (spec.k_petiole - spec.k_tip) * weight)
    d = spec.damping * (spec.d_tip + (spec.d_petiole - spec.d_tip) * weight)
    owner = np.repeat(np.arange(len(start) - 1), np.diff(start))
    k_sum = np.bincount(owner, k, minlength=len(start) - 1)
    d_sum = np.bincount(owner, d, minlength=len(start) - 1)
    k_sum += spec.tie * spec.stiffness * spec.k_petiole * template.leaf_vertex_petiole
    d_sum += spec.damping * spec.d_petiole * template.leaf_vertex_petiole
    omega = math.sqrt(2.0 * float(k_sum.max(initial=0.0)))
    return max(1, math.ceil(omega * dt), math.ceil(2.0 * float(d_sum.max(initial=0.0)) * dt))


def drive(model, params, state) -> None:
    """Steps 1-2: per leaf, the vertex with the largest |a_vp h / R| and its force."""
    model.backend.launch("leaves", "leaves_drive", model.dims["leaves"], params, model, state)


def integrate(model, params, state) -> None:
    """Step 3, in ``params.leaf_substeps`` substeps: springs, the driver's force, the petiole tie;
    after each, the strain limiter and the petiole clamp (improved fidelity)."""
    n = params.leaf_substeps
    for k in range(n):
        substep = dict(leaf_dt=params.dt / n, leaf_alpha=(k + 1) / n)
        model.backend.launch("leaves", "leaves_integrate", model.dims["leaves"], params, model, state, **substep)
        if params.leaf_strain_limit > 0 or params.leaf_petiole_slack >= 0:
            limit(model, params, state, **substep)


def limit(model, params, state, leaf_dt: float, leaf_alpha: float) -> None:
    """Per leaf: the petiole row within its slack of the twig, the triangle edges within the
    strain limit of their rest lengths (position-based; velocities follow the moves)."""
    model.backend.launch("leaves", "leaves_limit", model.dims["leaves"], params, model, state, leaf_dt=leaf_dt,
                         leaf_alpha=leaf_alpha)


def carry(model, params, state) -> None:
    """Every leaf where its twig carries its rest shape, at rest."""
    model.backend.launch("leaves", "leaves_carry", model.dims["leaf_vertices"], params, model, state)
