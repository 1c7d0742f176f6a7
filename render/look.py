"""What the forest is made of, as arrays the renderer loads once: the ground's procedural textures
and the leaves' colours. Pure NumPy and seeded, so that every frame, process and machine draws
the same ground and the same crowns; the Mitsuba adapter only loads what this returns.

The ground reads as a meadow from variation at two sets of scales: a blend between lush grass
and dry grass and soil, varying continuously from 1 m to 100 m (a mask over a 320 m tile, too
large to see repeat), and within each, clumps of 2 cm to 75 cm (tiles of 6 and 9 m, sizes chosen
apart so that their repeats do not line up; their spectra are cut below an eighth of the tile,
so a tile has nothing large enough to be recognised as it repeats). Each texture is periodic
by construction (shaped white noise through an FFT), so tiles join without seams. Mitsuba's
bitmaps have no MIP-maps: far away a pixel averages many texels only over its samples, so the
fine scales carry modest contrast (the sampling noise they leave is the path tracer's own).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DRY_SOIL = np.array([0.25, 0.22, 0.12])  # linear albedo of dry grass over soil
MASK_TILE = 320.0   # m: the dry-patch mask repeats this far apart
GRASS_TILE = 6.0    # m
SOIL_TILE = 9.0     # m
DRY_SHARE = 0.25    # of the ground mostly dry


def periodic_noise(size: int, slope: float, seed: int, smallest: float = 1.0, largest: float | None = None,
                   stretch: float = 1.0) -> np.ndarray:
    """(size, size) tileable noise, zero mean and unit standard deviation, with a power spectrum
    falling as 1/f^slope between wavelengths of ``smallest`` and ``largest`` texels (default: the
    tile); ``stretch`` > 1 draws features that many times longer down the rows (axis 0) than across."""
    rng = np.random.default_rng(seed)
    f = (np.fft.fftfreq(size)[:, None] * stretch) ** 2 + np.fft.rfftfreq(size)[None, :] ** 2
    f = np.sqrt(f)
    amplitude = np.where(f > 0, np.maximum(f, 1.0 / size) ** (-slope / 2), 0.0)
    amplitude[f > 1.0 / max(smallest, 1.0)] = 0.0
    if largest is not None:
        amplitude[f < 1.0 / largest] = 0.0
    spectrum = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) * amplitude
    noise = np.fft.irfft2(spectrum, s=(size, size))
    return (noise - noise.mean()) / max(noise.std(), 1e-12)


def _smoothstep(x, lo, hi):
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass
class GroundTextures:
    """Linear-RGB albedo and roughness of the two ground layers and the mask that blends them
    (1: dry), each with the tile size in metres it repeats at."""
    grass_albedo: np.ndarray     # (n, n, 3) float32
    grass_roughness: np.ndarray  # (n, n, 1) float32
    soil_albedo: np.ndarray      # (n, n, 3) float32
    soil_roughness: np.ndarray   # (n, n, 1) float32
    dry_mask: np.ndarray         # (m, m, 1) float32 in [0, 1]
    grass_tile: float = GRASS_TILE
    soil_tile: float = SOIL_TILE
    mask_tile: float = MASK_TILE


def ground_textures(colour, variation: float, seed: int, size: int = 512, mask_size: int = 1024) -> GroundTextures:
    """The meadow around ``colour`` (the mean albedo of its lush grass); ``variation`` in [0, 1]
    scales every contrast (0: a flat ground of ``colour``)."""
    colour = np.asarray(colour, np.float64)
    v = float(variation)
    seeds = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x6D656164]).generate_state(6)
    fine = lambda k, slope: periodic_noise(size, slope, seeds[k], smallest=1.5, largest=size / 8)
    # grass: clumps, lighter and yellower where they catch more dry blades (red moves, blue stays)
    clumps, hue = fine(0, 1.5), fine(1, 2.0)
    grass = colour * np.exp(0.3 * v * clumps)[..., None]
    grass[..., 0] *= np.exp(0.25 * v * hue)
    soil = DRY_SOIL * np.exp(0.3 * v * fine(2, 1.5))[..., None]
    soil = colour + (soil - colour) * v  # variation 0: nothing to tell the layers apart
    # lush to dry: a 1/f^2.5 field from 1 m to 100 m, a third of the ground mostly dry
    field = periodic_noise(mask_size, 2.5, seeds[3], smallest=3.0, largest=mask_size * 100.0 / MASK_TILE)
    edge = np.quantile(field, 1.0 - DRY_SHARE)
    mask = _smoothstep(field, edge - 0.5, edge + 0.5) * v
    grass_rough = np.clip(0.8 + 0.08 * v * fine(4, 1.0), 0.3, 1.0)
    soil_rough = np.clip(0.6 + 0.1 * v * fine(5, 1.5), 0.3, 1.0)
    f32 = lambda a: np.ascontiguousarray(np.clip(a, 0.0, 0.95), np.float32)
    return GroundTextures(f32(grass), f32(grass_rough[..., None]), f32(soil), f32(soil_rough[..., None]),
                          f32(mask[..., None]))


BARK_TILE = (1.0, 2.0)  # the bark texture: once around a trunk, and 2 m up it


def bark_texture(colour, variation: float, seed: int, size: int = 256) -> np.ndarray:
    """(size, size, 3) linear albedo of bark, rows up the trunk: furrows (features 6x longer up
    than across, darker in the cracks) around ``colour``; ``variation`` 0: flat."""
    seeds = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x6261726B]).generate_state(2)
    furrows = periodic_noise(size, 2.2, seeds[0], smallest=1.5, stretch=6.0)
    grain = periodic_noise(size, 1.0, seeds[1], smallest=1.5)
    shade = np.exp(float(variation) * (0.45 * furrows - 0.25 * np.maximum(-furrows - 1.0, 0.0) + 0.12 * grain))
    return np.ascontiguousarray(np.clip(np.asarray(colour, np.float64) * shade[..., None], 0.0, 0.95), np.float32)


def leaf_colours(base_by_tree: np.ndarray, leaf_tree: np.ndarray, leaf_count: int, copies: int,
                 variation: float, seed: int) -> np.ndarray:
    """(copies * leaf_count, 3) linear RGB per rendered leaf (copy k of leaf l at k * leaf_count + l):
    the tree's base colour (``base_by_tree`` (T, 3)) turned by a per-tree shift of value and hue
    (some crowns darker and bluer, some lighter and yellower) and a smaller per-leaf one, both
    scaled by ``variation`` (0: every leaf its tree's colour)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x6C656166]))
    trees = len(base_by_tree)
    v = float(variation)
    tree_value = rng.normal(0.0, 1.0, trees)
    tree_hue = rng.normal(0.0, 1.0, trees)
    leaf_value = rng.normal(0.0, 1.0, copies * leaf_count)
    leaf_hue = rng.normal(0.0, 1.0, copies * leaf_count)
    tree = np.tile(np.asarray(leaf_tree, np.int64), copies)
    warm = np.array([1.0, 0.35, -0.3])  # towards yellow; negative: towards a deeper, bluer green
    value = np.exp(v * (0.9 * tree_value[tree] + 0.5 * leaf_value))
    hue = 1.0 + v * (0.6 * tree_hue[tree] + 0.35 * leaf_hue)[:, None] * warm
    colour = np.asarray(base_by_tree, np.float64)[tree] * value[:, None] * np.maximum(hue, 0.2)
    return np.ascontiguousarray(np.clip(colour, 0.0, 0.95), np.float32)
