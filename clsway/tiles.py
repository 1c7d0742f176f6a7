"""Tiles of trees: the forest cut into N groups that simulate apart and give, together, the whole
forest's frames bit for bit (docs/method.md, "Tiles").

Given the wind (never deflected by trees), a tree's motion depends on its own lattice only, and
its frame on its own state and, with contacts, on the capsules of the trees around it
(contacts.cl). A tile therefore simulates its own trees plus, with contacts on, a halo: the
trees whose boxes come within ``HALO_GAP`` of its own (ring 1, whose capsules push the tile's),
and those within it of ring 1 (ring 2: the tile's leaves are tested against ring 1's capsules
*as pushed*, and ring 1 is pushed by ring 2). Only the tile's own trees reach its frames.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

# m: two trees whose lattice boxes are this far apart can never touch. A capsule leaves its
# tree's box by at most the tree's sway (under 1 m at the crown in the shipped scenes' strongest
# wind); two such excursions facing each other stay under this.
HALO_GAP = 2.0
HALO_RINGS = 2


@dataclass(frozen=True)
class TileSpec:
    """Tile ``index`` (1-based) of ``count``."""
    index: int
    count: int

    def __post_init__(self):
        if not 1 <= self.index <= self.count:
            raise ValueError(f"tile {self.index}/{self.count}: the index must be between 1 and the count")

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    @property
    def folder(self) -> str:
        """The tile's folder name in a cache: ``K-of-N``."""
        return f"{self.index}-of-{self.count}"

    @classmethod
    def parse(cls, text: str) -> "TileSpec":
        m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
        if not m:
            raise ValueError(f"tile {text!r}: expected K/N (e.g. 2/8: the second of 8 tiles)")
        return cls(int(m.group(1)), int(m.group(2)))


WHOLE = TileSpec(1, 1)


def partition(tree_xz: np.ndarray, count: int) -> list[np.ndarray]:
    """The trees (rows of ``tree_xz``, (T,2) positions on the ground) in ``count`` tiles of
    (within one) equal size, by recursive bisection of the longer side: compact tiles, so halos
    stay thin. Each tile's trees ascending; deterministic (ties by index)."""
    if count < 1:
        raise ValueError(f"tile count must be at least 1, got {count}")
    if count > len(tree_xz):
        raise ValueError(f"{count} tiles for {len(tree_xz)} trees: at most one tile per tree")
    out: list[np.ndarray] = []

    def split(trees: np.ndarray, n: int) -> None:
        if n == 1:
            out.append(np.sort(trees).astype(np.int32))
            return
        xz = tree_xz[trees]
        axis = int(np.argmax(np.ptp(xz, axis=0))) if len(trees) else 0
        order = trees[np.lexsort((trees, xz[:, axis]))]
        left = n // 2
        cut = int(round(len(trees) * left / n))
        split(order[:cut], left)
        split(order[cut:], n - left)

    split(np.arange(len(tree_xz)), int(count))
    return out


def halo(tree_lo: np.ndarray, tree_hi: np.ndarray, own: np.ndarray, gap: float = HALO_GAP,
         rings: int = HALO_RINGS) -> np.ndarray:
    """Global indices (ascending) of the trees not in ``own`` within ``rings`` rings of it: a tree
    is a neighbour of another when their (T,3) boxes come within ``gap`` metres."""
    inside = np.zeros(len(tree_lo), bool)
    inside[own] = True
    front = np.asarray(own)
    for _ in range(rings):
        if not len(front):
            break
        lo, hi = tree_lo[front] - gap, tree_hi[front] + gap
        near = np.zeros(len(tree_lo), bool)
        # a tree is near the front where its box meets some front box grown by the gap
        for start in range(0, len(front), 256):
            a, b = lo[start:start + 256], hi[start:start + 256]
            meets = np.all((tree_lo[None] <= b[:, None]) & (tree_hi[None] >= a[:, None]), axis=2)
            near |= meets.any(axis=0)
        front = np.flatnonzero(near & ~inside)
        inside[front] = True
    inside[own] = False
    return np.flatnonzero(inside).astype(np.int32)
