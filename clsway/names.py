"""The names a tree goes by in the outputs: its prim in the USD cache and layout, its object in the
EXRs' Cryptomatte layers. One home below both, so that a tree picked in comp is the prim of the
same name in the DCC."""
from __future__ import annotations


def tree_name(tree: int) -> str:
    """The prim name of a tree (and, in the EXRs, its object name)."""
    return f"tree_{tree:04d}"
