"""Reference for kernels/watchdog.cl."""
from __future__ import annotations

import numpy as np

from ..constants import WATCH_BLOCK


def watchdog_scan(count, watch_rows, watch_value, watch_block_norm2, watch_block_bad):
    rows = np.asarray(watch_value, np.float32).reshape(-1, 3)[:watch_rows]
    finite = np.isfinite(rows).all(axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        norm2 = np.where(finite, (rows[:, 0] * rows[:, 0] + rows[:, 1] * rows[:, 1]) + rows[:, 2] * rows[:, 2], 0)
    pad = count * WATCH_BLOCK - len(rows)
    norm2 = np.pad(norm2.astype(np.float32), (0, pad)).reshape(count, WATCH_BLOCK)
    bad = np.pad(~finite, (0, pad)).reshape(count, WATCH_BLOCK)
    watch_block_norm2[:count] = norm2.max(axis=1)
    watch_block_bad[:count, 0] = bad.sum(axis=1)
    first = np.argmax(bad, axis=1) + np.arange(count) * WATCH_BLOCK
    watch_block_bad[:count, 1] = np.where(bad.any(axis=1), first, -1)
