"""The voxel particles' motion (paper section 3): F_vp = F_big + noise + Pf_m (+ tether, damping),
semi-implicit Euler, the bottom layer pinned (kernels/lattice.cl)."""
from __future__ import annotations

LAUNCH_ARGS: dict = {}


def integrate(model, params, state) -> None:
    """One step of every voxel particle; records a_vp in particle_accel."""
    model.backend.launch("lattice", "lattice_integrate", model.dims["particles"], params, model, state)
