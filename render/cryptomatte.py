"""Cryptomatte (specification 1.2) layers from per-sample ID passes.

Mitsuba's film averages samples into pixels and keeps no per-pixel lists of what each sample
hit, so the renderer draws the ID pass one sample a pixel at a time (``samples`` passes with
their own seeds) and this module counts, per pixel, how many samples saw each name: coverage is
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
    index = np.where(sample_index < 0, len(names), sample_index)
    # per sample, how many of the pixel's samples saw the same name
    count = np.zeros(index.shape, np.int32)
    for t in range(samples):
        count += index == index[t][None]
    count[index == len(names)] = 0
    channels = {}
    rank_id = np.zeros((ranks, height, width), np.float32)
    rank_cov = np.zeros((ranks, height, width), np.float32)
    for r in range(ranks):
        # the best-covered remaining name per pixel (ties: the smaller index, so the same on every machine)
        score = count.astype(np.int64) * (len(names) + 2) + (len(names) - index)
        best = np.argmax(score, axis=0)
        chosen = np.take_along_axis(index, best[None], 0)[0]
        cov = np.take_along_axis(count, best[None], 0)[0]
        rank_id[r] = np.where(cov > 0, ids[chosen], 0.0)
        rank_cov[r] = cov / samples
        count[index == chosen[None]] = 0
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
