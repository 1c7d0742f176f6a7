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


# The relax's step puts the lattice's fastest mode at omega dt = RELAX_OMEGA_DT of the explicit limit
# 2 at the links' small-strain stiffness (the loader's bound for the real step, Scene.validate):
# a link compressed to d of its rest length is k_link / d^2 stiff, so the step stays stable down to
# d = 0.75 everywhere at once, and much further where only a few links compress (one particle's
# links are a fraction of the checkerboard mode's 17.3 k_link). Polyak's optimal heavy-ball step, the
# relax before 2026-12-25, put that mode at 1.93: the forcing's equilibrium compresses some links by
# half, and the relax ran away there (docs/method.md, "The start").
RELAX_OMEGA_DT = 1.5


def relax_schedule(params) -> tuple[float, float]:
    """(step, damping) of :func:`relax`: the step from the fastest mode's bound (above), the damping
    critical for the slowest, the tether's (2 sqrt(k_tether) = 2 w): the underdamped modes then
    decay as exp(-w t), the tether's critically damped one as (1 + w t) exp(-w t)."""
    fastest = math.sqrt(params.lattice_k_tether + 17.3 * params.lattice_k_link)
    step = RELAX_OMEGA_DT / fastest
    # a tether far stiffer than the links would ask for more than the whole velocity a step
    return step, min(2.0 * math.sqrt(params.lattice_k_tether), 1.0 / step)


def relax(model, params, state, iterations: int) -> None:
    """Bring the voxel particles to equilibrium with the forcing they feel now (noise, gusts and
    F_big as they stand, held fixed): the lattice's own motion under that forcing, damped, at the
    step and damping of :func:`relax_schedule`. A damped motion loses energy (dE/dt = -c |v|^2, E
    the kinetic plus the links', the tether's and the held forcing's potential) at any strain, and
    the explicit step conserves a nearby energy while the fastest mode stays under omega dt = 2, so
    it settles into a minimum whatever the forcing, at the rates of :func:`relax_schedule` (measured
    on a conifer under 4 m/s^2 of gusts: the median particle 1/9 of its displacement from the
    equilibrium after 60 iterations, 1/130 after 120). Needs a tether (without one the slow modes'
    rate is not bounded: no relax, the start is at rest); velocities are left at zero."""
    if iterations <= 0 or params.lattice_k_tether <= 0:
        return
    step, damping = relax_schedule(params)
    settle = replace(params, dt=step, lattice_damping=damping)
    state.zero("particle_vel")
    for _ in range(iterations):
        integrate(model, settle, state)
    state.zero("particle_vel")
    state.zero("particle_accel")
