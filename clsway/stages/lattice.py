"""The voxel particles' motion (paper section 3): F_vp = F_big + noise + Pf_m (+ tether, damping),
semi-implicit Euler, the bottom layer pinned (kernels/lattice.cl)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..constants import NEIGHBOR_COUNT
from ..fields import Scalar

_BLOCKS = {"lattice_blocks": Scalar(np.int32, "", "lattice blocks (work-items: LATTICE_LANES particles each)")}
LAUNCH_ARGS = {"lattice_rest_link": _BLOCKS, "lattice_integrate": {
    **_BLOCKS, "noise_blend": Scalar(np.float32, "", "w: the step's noise is (1 - w) prev + w value (1: the last sample)")}}


# Arithmetic floor of lattice_integrate (clsway bench), counted on kernels/lattice.cl, a square
# root or a division as one flop (they cost more: a floor), a multiply-add as two, like the
# measured peak. Per link: r (3), |r|^2 (5), the square root (1), rest - d, rest * that, / d^2
# (3), the sum (6); per particle: the noise blend (9), + F_big (3), k_link (link sum - rest link)
# (6), tether (6), damping (6), v and x (12).
LINK_FLOPS, PARTICLE_FLOPS = 18, 42


def flops(model, params) -> dict[str, float]:
    """Floor of the flops each of this stage's launches does in one step (kernel -> flops)."""
    return {"lattice_integrate": float(model.dims["particles"]) * (NEIGHBOR_COUNT * LINK_FLOPS + PARTICLE_FLOPS)}


def rest_link(model) -> None:
    """The link sum of the nominal rest lengths h {1, sqrt2, sqrt3} on the float32 rest pose: round-
    off, which integrate takes off so that rest is an exact equilibrium. Once, after the build
    (and after the trees are placed)."""
    blocks = model.dims["lattice_blocks"]
    model.backend.launch("lattice", "lattice_rest_link", model.dims["particles"], model, items=blocks, lattice_blocks=blocks)


def integrate(model, params, state, noise_blend: float = 1.0) -> None:
    """One step of every voxel particle; records a_vp in particle_accel. ``noise_blend``: where
    this step lies between the last two noise samples (see :func:`noise_blend`)."""
    blocks = model.dims["lattice_blocks"]
    model.backend.launch("lattice", "lattice_integrate", model.dims["particles"], params, model, state, items=blocks,
                         lattice_blocks=blocks, noise_blend=noise_blend)


def noise_blend(step: int, stride: int) -> float:
    """The weight of the newest noise sample at ``step``: the sample drawn at the start of a
    noise interval is reached at its last step, (j + 1) / stride at its step j (1 every step where
    the noise is sampled every step)."""
    return ((step % stride) + 1) / stride


def relax(model, params, state, iterations: int) -> None:
    """Bring the voxel particles to equilibrium with the forcing they feel now (noise, gusts and
    F_big as they stand, held fixed): heavy-ball iterations (Polyak) of the lattice step itself,
    with the step and damping chosen from the stiffness's bounds [k_tether, k_tether + 17.3
    k_link] (the tether makes the lowest positive), so that the error falls by (sqrt(kappa) - 1)
    / (sqrt(kappa) + 1) an iteration. Needs a tether; velocities are left at zero."""
    low, high = params.lattice_k_tether, params.lattice_k_tether + 17.3 * params.lattice_k_link
    if iterations <= 0 or low <= 0:
        return
    alpha = 4.0 / (math.sqrt(high) + math.sqrt(low)) ** 2
    ratio = math.sqrt(high / low)
    beta = ((ratio - 1) / (ratio + 1)) ** 2
    step = math.sqrt(alpha)
    heavy_ball = replace(params, dt=step, lattice_damping=(1 - beta) / step)
    state.zero("particle_vel")
    for _ in range(iterations):
        integrate(model, heavy_ball, state)
    state.zero("particle_vel")
    state.zero("particle_accel")
