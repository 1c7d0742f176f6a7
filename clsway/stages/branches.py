"""Branches (paper section 2.3, step 4): bone tips driven by their voxel particle (F = a_vp / R),
IK over each tree's bones, SSD skinning of the branch vertices (kernels/branches.cl)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

LAUNCH_ARGS: dict = {}


def root_anchor(height: np.ndarray, root_height: float) -> np.ndarray:
    """(n,) float32 share of its rest position each branch vertex at ``height`` m above its tree's
    base keeps: 1 - smoothstep(0, root_height, height), so the trunk's ring at the ground stays
    put and the skinned motion grows from it with zero slope, as a beam clamped at its foot bends
    (the first bone's tilt alone moves the ring). ``root_height`` 0: 0 everywhere (plain SSD)."""
    if root_height <= 0:
        return np.zeros(len(height), np.float32)
    u = np.clip(np.asarray(height, np.float64) / root_height, 0.0, 1.0)
    return (1.0 - u * u * (3.0 - 2.0 * u)).astype(np.float32)


def drive(model, params, state) -> None:
    """Every bone tip (end effector) accelerates by a_vp h / R; its home is its rest tip moved by
    its voxel particle's displacement."""
    model.backend.launch("branches", "branches_drive", model.dims["bones"], params, model, state)


def solve(model, params, state) -> None:
    """Per tree, serially over its bones: targets pulled home, a FABRIK pass, the SSD matrices
    (bone_matrix_next: the launch makes them this step's, the old ones the previous step's)."""
    model.backend.launch("branches", "branches_solve", model.dims["trees"], params, model, state, local_size=1)


def skin(model, params, state) -> None:
    """Linear blend skinning of every branch vertex (up to SKIN_BONES bones each)."""
    model.backend.launch("branches", "branches_skin", model.dims["branch_vertices"], params, model, state)


def place(model, params, state, passes: int = 8) -> None:
    """Bones at rest where their voxel particles now are: each tip's home (its rest tip moved by
    its particle's displacement), IK passes with the targets held there, no velocity; both
    buffers of bone_matrix hold the result, and the branch vertices are skinned to it."""
    drive(model, replace(params, dt=0.0), state)  # homes only: no acceleration, no motion
    held = replace(params, bone_return_rate=1e9)  # each solve pulls every target fully home
    for _ in range(passes):
        solve(model, held, state)
    state.zero("tip_vel")
    state.write("bone_matrix", state.host("bone_matrix"), back=True)
    skin(model, params, state)
