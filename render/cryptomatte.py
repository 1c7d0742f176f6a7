"""Cryptomatte (specification 1.2) layers from per-sample ID passes.

Mitsuba's film averages samples into pixels and keeps no per-pixel lists of what each sample
hit, so the renderer draws the ID pass on a film of side x side pixels a pixel, one sample each
(``MitsubaForest.id_samples``), and this module counts, per pixel, how many samples saw each name: coverage is
that count over the samples, so a pixel's coverages sum to the fraction of its samples that hit
something named (the sky is nothing). The ``RANKS`` best-covered names of a pixel, largest
first (ties: the smaller ID first), go into ``<Layer>00..`` as (id, coverage) pairs, two per
RGBA channel set; IDs are MurmurHash3_32 of the UTF-8 name as a float32 (exponent 0 or 255
avoided as the specification says); the header holds the name, hash, conversion and manifest.
"""
from __future__ import annotations

import json

import numpy as np

RANKS = 6  # the specification's usual depth: 3 RGBA channel sets
FEW_NAMES = 16  # up to this many names, a layer counts each name over the samples rather than each sample's


def name_hash(name: str) -> int:
    """MurmurHash3_32 (seed 0) of the UTF-8 name, adjusted as the specification says so that its
    bits read as a finite, normal-or-zero float32."""
    import mmh3
    h = mmh3.hash(name.encode("utf-8"), 0, signed=False)
    exponent = (h >> 23) & 0xFF
    if exponent in (0, 255):
        h ^= 1 << 23
    return h


def name_id(name: str) -> np.float32:
    return np.array([name_hash(name)], np.uint32).view(np.float32)[0]


def layer_key(layer: str) -> str:
    """The 7 hex digits of the layer name's hash that key its header attributes."""
    import mmh3
    return f"{mmh3.hash(layer.encode('utf-8'), 0, signed=False):08x}"[:7]


def layer(layer_name: str, sample_index: np.ndarray, names: list[str], ranks: int = RANKS) -> tuple[dict, dict]:
    """(channels, header attributes) of one Cryptomatte layer. ``sample_index``: (S,H,W) int,
    per sample the index into ``names`` of what it hit, -1 for nothing."""
    samples, height, width = sample_index.shape
    ids = np.array([name_id(n) for n in names] + [np.float32(0)], np.float32)
    none = len(names)
    index = np.where(sample_index < 0, none, sample_index).astype(np.int32)
    if none <= FEW_NAMES:  # few names (materials, species): count each name, then rank the names
        count = np.stack([(index == k).sum(axis=0, dtype=np.int16) for k in range(none)]) if none else \
            np.zeros((0, height, width), np.int16)
        index = np.broadcast_to(np.arange(none, dtype=np.int32)[:, None, None], count.shape)
    else:  # per sample, how many of the pixel's samples saw the same name (at most `samples`: int16)
        count = np.zeros(index.shape, np.int16)
        for t in range(samples):
            count += index == index[t][None]
    # the best-covered name per pixel first; ties: the smaller index, so the same on every machine
    score = count.astype(np.int32) * (none + 2) + (none - index)
    score[(index == none) | (count == 0)] = -1
    if len(score) == 0:
        score, index, count = (np.full((1, height, width), v, dt) for v, dt in ((-1, np.int32), (none, np.int32), (0, np.int16)))
    channels = {}
    rank_id = np.zeros((ranks, height, width), np.float32)
    rank_cov = np.zeros((ranks, height, width), np.float32)
    for r in range(ranks):
        if r >= len(score) or not (score >= 0).any():  # no pixel has a name left: the rest stay 0
            break
        best = np.argmax(score, axis=0)[None]
        chosen = np.take_along_axis(index, best, 0)[0]
        taken = np.take_along_axis(score, best, 0)[0] >= 0
        cov = np.where(taken, np.take_along_axis(count, best, 0)[0], 0)
        rank_id[r] = np.where(taken, ids[chosen], 0.0)
        rank_cov[r] = cov / samples
        score[index == chosen[None]] = -1
    for k in range((ranks + 1) // 2):
        prefix = f"{layer_name}{k:02d}"
        a, b = 2 * k, 2 * k + 1
        channels[f"{prefix}.R"], channels[f"{prefix}.G"] = rank_id[a], rank_cov[a]
        channels[f"{prefix}.B"] = rank_id[b] if b < ranks else np.zeros((height, width), np.float32)
        channels[f"{prefix}.A"] = rank_cov[b] if b < ranks else np.zeros((height, width), np.float32)
    key = f"cryptomatte/{layer_key(layer_name)}"
    manifest = {n: f"{name_hash(n):08x}" for n in names}
    header = {f"{key}/name": layer_name, f"{key}/hash": "MurmurHash3_32", f"{key}/conversion": "uint32_to_float32",
              f"{key}/manifest": json.dumps(manifest, sort_keys=True)}
    return channels, header
