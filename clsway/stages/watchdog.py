"""The per-frame health check on the device (kernels/watchdog.cl): NaN, inf and the largest row
norm of a (n,3) field, from two numbers per block of rows, so that a frame downloads only what
the cache stores (at the paper's 200 trees the host scans of the velocities were 0.6 GB a frame)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import WATCH_BLOCK
from ..fields import Field, Scalar

LAUNCH_ARGS = {"watchdog_scan": {
    "watch_rows": Scalar(np.int32, "rows", "rows of the field checked"),
    "watch_value": Field(("rows", 3), np.float32, "m or m/s", "the field checked (bound by name per launch)", "watchdog"),
}}


def blocks(rows: int) -> int:
    return -(-int(rows) // WATCH_BLOCK)


@dataclass(frozen=True)
class Health:
    largest: float  # largest |row| over the finite rows (m/s or m)
    bad: int        # rows holding NaN or inf
    first_bad: int  # the first of them, -1 for none


def scan(model, state, field: str, rows: int) -> Health:
    """Check the first ``rows`` rows of the State field ``field``."""
    n = blocks(rows)
    if n == 0:
        return Health(0.0, 0, -1)
    model.backend.launch("watchdog", "watchdog_scan", n, model, state, watch_rows=rows, watch_value=field)
    norm2, bad = state.host_rows("watch_block_norm2", 0, n), state.host_rows("watch_block_bad", 0, n)
    flagged = np.flatnonzero(bad[:, 0])
    return Health(float(np.sqrt(norm2.max())), int(bad[:, 0].sum()),
                  int(bad[flagged[0], 1]) if len(flagged) else -1)
