"""Branches (paper section 2.3, step 4): bone tips driven by their voxel particle (F = a_vp / R),
IK over each tree's bones, SSD skinning of the branch vertices (kernels/branches.cl)."""
from __future__ import annotations

LAUNCH_ARGS: dict = {}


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
