"""Reference for kernels/foliage.cl: the same arithmetic in float32, vectorised over the vertices
(the renderer's NumPy placement where no OpenCL device is)."""
from __future__ import annotations

import numpy as np

f32 = np.float32


def lod_sizes(pixels: np.ndarray, lod_pixels: float, K: int) -> np.ndarray:
    """(K, L): copy k (1..K) fades from start down to start / 2 pixels; the last copy starts at 2x."""
    start = f32(lod_pixels) * (f32(1) + np.arange(1, K + 1, dtype=f32) / f32(K))[:, None]
    with np.errstate(divide="ignore"):
        t = np.clip(np.log2(pixels[None, :] / (f32(0.5) * start)), f32(0), f32(1))
    return t * t * (f32(3) - f32(2) * t)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.sqrt((x * x).sum(1, keepdims=True)), f32(1e-12))


def foliage_place(count, copies, vertex_count, camera_x, camera_y, camera_z, focal_px, lod_pixels, foliage_leaf_start,
                  foliage_vertex_order, foliage_vertex_mid, foliage_vertex_keep, foliage_vertex_weight, foliage_leaf_tip,
                  foliage_leaf_side, foliage_leaf_size, foliage_leaf_length, foliage_copy_turn, foliage_copy_offset,
                  foliage_copy_area, foliage_simulated_pos, foliage_pos):
    L, N, K = int(count), int(vertex_count), int(copies) - 1
    p = np.asarray(foliage_simulated_pos, f32).reshape(-1, 3)[:N]
    start = np.asarray(foliage_leaf_start, np.int64)
    leaf = np.empty(N, np.int64)
    leaf[np.asarray(foliage_vertex_order, np.int64)[:start[L]]] = np.repeat(np.arange(L), np.diff(start[:L + 1]))
    weight = np.asarray(foliage_vertex_weight, f32)[:N, None] * p
    a = np.stack([np.bincount(leaf, weight[:, k], L) for k in range(3)], 1).astype(f32)
    mid = p[np.asarray(foliage_vertex_mid, np.int64)[:N]]
    arm = mid + np.asarray(foliage_vertex_keep, f32)[:N, None] * (p - mid) - a[leaf]
    camera = np.array([camera_x, camera_y, camera_z], f32)
    pixels = np.asarray(foliage_leaf_length, f32)[:L] * f32(focal_px) / np.maximum(
        np.sqrt(((a - camera) ** 2).sum(1)), f32(1e-6))
    lod = lod_pixels > 0
    size = lod_sizes(pixels, lod_pixels, K) if lod and K else np.ones((K, L), f32)
    area = np.asarray(foliage_copy_area, f32).reshape(K, -1)[:, :L]
    grow = np.asarray(foliage_leaf_size, f32)[:L] * np.sqrt((f32(1) + area.sum(0)) / (f32(1) + (area * size * size).sum(0)))
    out = np.asarray(foliage_pos).reshape(-1, 3)
    out[:N] = a[leaf] + grow[leaf, None] * arm
    if not K:
        return
    t = _unit(p[np.asarray(foliage_leaf_tip, np.int64)[:L]] - a)
    n = _unit(np.cross(t, p[np.asarray(foliage_leaf_side, np.int64)[:L]] - a))
    F = np.stack([t, np.cross(n, t), n], 2)                            # (L, 3, 3) columns t, w, n
    Fv = F[leaf]
    local = np.einsum("vji,vj->vi", Fv, arm)                            # arm in its leaf's frame
    turn = np.asarray(foliage_copy_turn, f32).reshape(K, -1, 3, 3)[:, :L]
    offset = np.asarray(foliage_copy_offset, f32).reshape(K, -1, 3)[:, :L]
    for k in range(K):
        s = (size[k] * grow)[leaf, None]
        q = s * np.einsum("vij,vj->vi", turn[k][leaf], local) + offset[k][leaf]
        moved = a[leaf] + np.einsum("vij,vj->vi", Fv, q)
        if lod:
            moved[size[k][leaf] == 0] = np.nan  # gone: Embree leaves it out of the BVH
        out[(k + 1) * N:(k + 2) * N] = moved
