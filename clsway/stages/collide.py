"""Wind particles against voxel particles (paper eqs. 5 and 6): binning the live wind
particles into their wind's collision cells, then F_big per voxel particle (kernels/collide.cl)."""
from __future__ import annotations

import math

LAUNCH_ARGS: dict = {}


def scan_layout(cells: int) -> tuple[int, int]:
    """(cells per scan block, scan blocks) for collide's two-pass scan over ``cells`` counts:
    blocks of about the square root of the cells, so both passes are short."""
    size = max(256, math.ceil(math.sqrt(cells)))
    return size, math.ceil(cells / size)


def bin_wind(model, params, state) -> None:
    """A counting sort of the live wind particles into the cells of their wind's collision space:
    count (and mark occupied blocks), scan the counts in two deterministic passes, scatter."""
    backend = model.backend
    slots = model.dims["wind_slots"]
    state.zero("block_occupied")
    backend.launch("collide", "collide_count", slots, params, model, state)
    backend.launch("collide", "collide_scan_blocks", model.dims["scan_blocks"], params, model, state)
    backend.launch("collide", "collide_scan_cells", model.dims["scan_blocks"], params, model, state)
    backend.launch("collide", "collide_scatter", slots, params, model, state)


def gather(model, params, state) -> None:
    """F_big = sum over hits of c (v_wind - v_particle), per voxel particle, in fixed point."""
    model.backend.launch("collide", "collide_gather", model.dims["particles"], params, model, state)
