"""Wind particles against voxel particles (paper eqs. 5 and 6): binning the live wind
particles into their wind's collision cells, then F_big per voxel particle (kernels/collide.cl)."""
from __future__ import annotations

import math

import numpy as np

from ..fields import Scalar

LAUNCH_ARGS = {"collide_near": {"cell_rows": Scalar(np.int32, "", "rows of cells along x over all winds' spaces (the work-items)")},
               "collide_gather": {"lattice_blocks": Scalar(np.int32, "", "lattice blocks (work-items: LATTICE_LANES particles each)")}}


def scan_layout(cells: int) -> tuple[int, int]:
    """(cells per scan block, scan blocks) for collide's two-pass scan over ``cells`` counts:
    blocks of about the square root of the cells, so both passes are short."""
    size = max(256, math.ceil(math.sqrt(cells)))
    return size, math.ceil(cells / size)


def bin_wind(model, params, state) -> None:
    """A counting sort of the live wind particles into the cells of their wind's collision space:
    count, scan the counts in two deterministic passes, scatter; and mark the cells with a wind
    particle around them (the gather's early out)."""
    backend = model.backend
    slots = model.dims["wind_slots"]
    backend.launch("collide", "collide_count", slots, params, model, state)
    backend.launch("collide", "collide_scan_blocks", model.dims["scan_blocks"], params, model, state)
    backend.launch("collide", "collide_scan_cells", model.dims["scan_blocks"], params, model, state)
    backend.launch("collide", "collide_scatter", slots, params, model, state)
    rows = model.dims["cell_rows"]
    backend.launch("collide", "collide_near", model.dims["cells"], params, model, state, items=rows, cell_rows=rows)


def gather(model, params, state) -> None:
    """F_big = sum over hits of c (v_wind - v_particle), per voxel particle, in fixed point; a
    work-item per lattice block (its particles tested together against the cells around them)."""
    blocks = model.dims["lattice_blocks"]
    state.zero("tree_push")
    model.backend.launch("collide", "collide_gather", model.dims["particles"], params, model, state, items=blocks,
                         lattice_blocks=blocks)


def force_norm(model, state) -> None:
    """|F_big| of every voxel particle into particle_force_norm (for the frame, not the step)."""
    model.backend.launch("collide", "collide_force_norm", model.dims["particles"], model, state)
