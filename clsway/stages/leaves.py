"""Leaves (paper section 2.3, steps 1-3): each leaf's driver vertex (the one with the largest
F = a_vp / R), then the weighted mass-spring model (paper eq. 1) with the driver's force and, in
the improved fidelity, the petiole row's tie to its twig (kernels/leaves.cl)."""
from __future__ import annotations

import math

import numpy as np

from ..constants import LEAF_LANE_VERTICES, LEAF_LANES
from ..fields import Scalar
from ..trees.template import SPRING_BEND
from ..indexing import start_offsets

_SUBSTEP = {
    "leaf_dt": Scalar(np.float32, "s", "one leaf substep"),
    "leaf_alpha": Scalar(np.float32, "", "how far through the step the substep ends (the tie's moving target)"),
}
LAUNCH_ARGS = {"leaves_integrate": _SUBSTEP, "leaves_limit": _SUBSTEP,
               "leaves_drive": {"flutter_step": Scalar(np.int32, "steps", "the step, modulo the flutter table's length")}}

FLUTTER_PERIOD = 40.0  # s: the flutter table repeats after at least this long (each leaf reads it from its own offset)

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
    start = start_offsets(np.bincount(owner, minlength=len(template.leaf_vertex_rest)))
    return start, other[order].astype(np.int32), weight.astype(np.float32), limited.astype(np.uint8)


def flutter_table(dt: float, band: tuple[float, float], seed: int) -> np.ndarray:
    """(F,) float32: the flutter signal, one sample a step of ``dt``, F a power of two covering
    FLUTTER_PERIOD: white noise band-passed to ``band`` (Hz; the edges roll off over a tenth of
    an octave), periodic (cut in frequency), unit RMS. A leaf reads it from its own offset, so
    neighbouring leaves flutter independently; the same seed and step give the same table."""
    n = 1 << max(8, math.ceil(math.log2(FLUTTER_PERIOD / dt)))
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x666C7574])
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, dt)
    lo, hi = band
    octaves = np.where(f < lo, np.log2(lo / np.maximum(f, 1e-9)), np.where(f > hi, np.log2(np.maximum(f, 1e-9) / hi), 0.0))
    spectrum *= np.exp(-0.5 * (octaves / 0.1) ** 2)
    spectrum[0] = 0.0
    signal = np.fft.irfft(spectrum, n)
    return (signal / np.sqrt(np.mean(signal ** 2))).astype(np.float32)


def leaf_normals(template) -> np.ndarray:
    """(Lt,3) float32 unit normal of each template leaf at rest: the sum of its triangles'
    area-weighted normals (any leaf with triangles; +y where a leaf has none or no area)."""
    rest = np.asarray(template.leaf_vertex_rest, np.float64)
    tris = np.asarray(template.leaf_triangles, np.int64)
    out = np.zeros((template.leaf_count, 3))
    if len(tris):
        cross = np.cross(rest[tris[:, 1]] - rest[tris[:, 0]], rest[tris[:, 2]] - rest[tris[:, 0]])
        np.add.at(out, np.asarray(template.leaf_vertex_leaf)[tris[:, 0]], cross)
    length = np.linalg.norm(out, axis=1)
    out = np.where(length[:, None] > 0, out / np.maximum(length, 1e-30)[:, None], [0.0, 1.0, 0.0])
    return out.astype(np.float32)


def leaf_across(template) -> np.ndarray:
    """(Nt,) float32 place of each leaf vertex across its leaf, -1 .. 1: its offset from the
    petiole row's middle along that row, over the leaf's largest such offset (0 for every vertex
    of a leaf whose petiole row is one vertex: no twist)."""
    rest = np.asarray(template.leaf_vertex_rest, np.float64)
    petiole = np.asarray(template.leaf_vertex_petiole) == 1
    leaf = np.asarray(template.leaf_vertex_leaf, np.int64)
    L = template.leaf_count
    count = np.bincount(leaf[petiole], minlength=L).astype(np.float64)
    middle = np.stack([np.bincount(leaf[petiole], rest[petiole, k], L) for k in range(3)], 1) / np.maximum(count, 1)[:, None]
    first = np.full(L, -1, np.int64)
    last = np.full(L, -1, np.int64)
    idx = np.flatnonzero(petiole)
    first[leaf[idx[::-1]]] = idx[::-1]
    last[leaf[idx]] = idx
    axis = np.where((first >= 0)[:, None], rest[np.maximum(last, 0)] - rest[np.maximum(first, 0)], 0.0)
    length = np.linalg.norm(axis, axis=1)
    axis = axis / np.maximum(length, 1e-30)[:, None]
    along = np.einsum("ij,ij->i", rest - middle[leaf], axis[leaf])
    widest = np.zeros(L)
    np.maximum.at(widest, leaf, np.abs(along))
    out = np.where((length[leaf] > 0) & (widest[leaf] > 0), along / np.maximum(widest[leaf], 1e-30), 0.0)
    return np.clip(out, -1.0, 1.0).astype(np.float32)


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
    pull = spec.tie * spec.stiffness * spec.k_petiole * petiole + spec.hold * (1.0 - petiole)
    omega = math.sqrt(_laplacian_peak(template, k, pull))
    c = _laplacian_peak(template, d, spec.damping * spec.d_petiole * petiole)
    return max(1, math.ceil(omega * dt), math.ceil(c * dt))


def drive(model, params, state, step: int) -> None:
    """Steps 1-2: per leaf, the vertex with the largest |a_vp h / R| and its force; and, with
    flutter, each leaf's flap and twist at ``step``."""
    model.backend.launch("leaves", "leaves_drive", model.dims["leaves"], params, model, state,
                         flutter_step=int(step) % max(params.flutter_samples, 1))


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
