"""Index arithmetic shared by the build, the caches and the references."""
from __future__ import annotations

import numpy as np


def start_offsets(sizes, dtype=np.int32) -> np.ndarray:
    """(n+1,) CSR start offsets of consecutive runs of ``sizes`` (n,): 0, then the running sum
    (the last entry is the total)."""
    sizes = np.asarray(sizes)
    out = np.zeros(len(sizes) + 1, dtype)
    np.cumsum(sizes, out=out[1:], dtype=dtype)
    return out
