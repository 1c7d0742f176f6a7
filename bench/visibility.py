"""Can a viewer see the wind road? Measured from the rendered frames alone.

    python bench/visibility.py SCENE --cache DIR --exr 'out/shot.####.exr'
                               [--noise-exr other_seed.0010.exr] [--frames 10-40] [--json F] [--map F.png]

Per pixel, two motions between each frame f and f+1: the forward motion vectors (px a frame,
the EXR's ``forward.u/v``) and the change of log luminance (render with ``render.seed_mode = "camera"`` or ``"fixed"``, so
that a pixel whose surface did not move keeps its Monte Carlo noise; ``--noise-exr``: the first
frame rendered again with another ``--seed``, whose difference from it measures the noise, taken
off every tile's mean square change). The frame is cut into 16 x 16 tiles; a tile belongs to the
road when at least half its pixels show trees within 4 m of the first wind path (trunk to path
spline, across it, as bench/motion.py), off the road when half show trees over 20 m from it.

Printed per motion: the median and p90 over road tiles and frame pairs, the median over off-road
ones, their ratio, and the ROC AUC of telling a road tile from an off-road one by its motion (0.5:
no better than chance). Controls: the same with the road band moved ``--shift`` (30) m sideways
either way (bands the wind does not cross: the AUC falls to 0.5 or below; none where no tree
stands there), and the noise pair itself as if it were motion (two seeds of one frame: AUC near
0.5, so the luminance measure is not noise).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from clsway.render.exr import existing_frames, frame_path, read_exr

import clsway
from bench.road import OFF_M, ROAD_M, first_path, tree_distances
from clsway.path import WindPath

TILE = 16
SHIFT_M = 30.0


def shifted(path: WindPath, metres: float) -> WindPath:
    """The path moved ``metres`` sideways (across its overall direction, on the ground)."""
    d = path.points[-1] - path.points[0]
    across = np.array([-d[2], 0.0, d[0]])
    across /= np.linalg.norm(across)
    return WindPath(path.points + metres * across, path.kind)


def log_luminance(channels) -> np.ndarray:
    L = 0.2126 * channels["R"] + 0.7152 * channels["G"] + 0.0722 * channels["B"]
    L = np.asarray(L, np.float64)
    return np.log(np.maximum(L, 1e-4 * max(float(np.median(L)), 1e-12)))


def tiles(a: np.ndarray) -> np.ndarray:
    """(H,W) -> (tiles_y, tiles_x, TILE*TILE), the frame cropped to whole tiles."""
    h, w = (a.shape[0] // TILE) * TILE, (a.shape[1] // TILE) * TILE
    return a[:h, :w].reshape(h // TILE, TILE, w // TILE, TILE).swapaxes(1, 2).reshape(h // TILE, w // TILE, -1)


def pixel_classes(tree_id: np.ndarray, road: np.ndarray, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H,W) masks of the pixels that show a road tree, and an off-road tree."""
    index = np.rint(tree_id).astype(np.int64) - 1  # -1: no tree
    seen = index >= 0
    on_road = np.zeros(index.shape, bool)
    on_road[seen] = road[index[seen]]
    off_road = np.zeros(index.shape, bool)
    off_road[seen] = off[index[seen]]
    return on_road, off_road


def tile_values(values: np.ndarray, mask: np.ndarray, how) -> tuple[np.ndarray, np.ndarray]:
    """Per tile whose pixels are at least half in ``mask``: ``how`` (np.nanmedian or np.nanmean)
    of ``values`` over those pixels; returns (values of such tiles, their (y, x) flags map)."""
    m = tiles(mask)
    chosen = m.mean(2) >= 0.5
    v = np.where(m, tiles(values), np.nan)[chosen]
    return how(v, axis=1) if len(v) else np.zeros(0), chosen


def auc(positive: np.ndarray, negative: np.ndarray) -> float | None:
    """ROC AUC: the chance that a random positive scores above a random negative (ties half)."""
    if len(positive) == 0 or len(negative) == 0:
        return None
    values = np.concatenate([positive, negative])
    order = values.argsort(kind="mergesort")
    ranks = np.empty(len(values))
    sorted_values = values[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_values, return_index=True, return_counts=True)
    mean_rank = first + (counts - 1) / 2.0 + 1
    ranks[order] = np.repeat(mean_rank, counts)
    u = ranks[: len(positive)].sum() - len(positive) * (len(positive) + 1) / 2
    return float(u / (len(positive) * len(negative)))


def summary(road: np.ndarray, off: np.ndarray) -> dict:
    if len(road) == 0 or len(off) == 0:
        return {"road_tiles": len(road), "off_tiles": len(off)}
    med_road, med_off = float(np.median(road)), float(np.median(off))
    a = auc(road, off)
    return {"road_median": round(med_road, 4), "road_p90": round(float(np.percentile(road, 90)), 4),
            "off_median": round(med_off, 4), "ratio": round(med_road / med_off, 2) if med_off > 0 else None,
            "auc": None if a is None else round(a, 3), "road_tiles": len(road), "off_tiles": len(off)}


def measure(scene_path: str, cache_dir: str, pattern: str, noise_exr: str | None = None, frames=None,
            map_path: str | None = None, shift: float = SHIFT_M, off_m: float = OFF_M) -> dict:
    scene = clsway.load_scene(scene_path)
    topology = clsway.open_cache(cache_dir).topology
    path = first_path(scene)
    if path is None:
        raise SystemExit(f"{scene_path}: no wind path, so no road to see")
    bands = {}
    for name, p in (("wind road", path), (f"control: band moved {shift:g} m sideways", shifted(path, shift)),
                    (f"control: band moved {-shift:g} m sideways", shifted(path, -shift))):
        d, _ = tree_distances(p, topology)
        bands[name] = (d < ROAD_M, d > off_m)
    available = existing_frames(pattern)
    wanted = set(available) if frames is None else set(frames)
    pairs = [f for f in available if f in wanted and f + 1 in available]
    if not pairs:
        raise SystemExit(f"{pattern}: no two consecutive frames to compare")
    noise_square = None
    if noise_exr:
        first, _ = read_exr(frame_path(pattern, pairs[0]))
        other, _ = read_exr(noise_exr)
        noise = log_luminance(other) - log_luminance(first)
        noise_square = tiles(noise ** 2).mean(2)  # E[(n1 - n2)^2] = 2 sigma^2 per pixel
    per_band = {name: {"vectors": ([], []), "luminance": ([], [])} for name in bands}
    vector_map = np.zeros(0)
    previous = None
    for f in pairs:
        now, _ = read_exr(frame_path(pattern, f))
        after, _ = read_exr(frame_path(pattern, f + 1))
        speed = np.hypot(now["forward.u"], now["forward.v"]).astype(np.float64)
        change = log_luminance(after) - log_luminance(now)
        tile_speed = np.median(tiles(speed), axis=2)
        vector_map = tile_speed if previous is None else vector_map + tile_speed
        previous = f
        for name, (road, off) in bands.items():
            for k, mask in enumerate(pixel_classes(now["tree.id"], road, off)):
                v, _ = tile_values(speed, mask, np.nanmedian)
                square, chosen = tile_values(change ** 2, mask, np.nanmean)
                if noise_square is not None:
                    square = square - noise_square[chosen]
                per_band[name]["vectors"][k].append(v)
                per_band[name]["luminance"][k].append(np.sqrt(np.maximum(square, 0.0)))
    out = {"scene": scene_path, "exr": pattern, "pairs": [pairs[0], pairs[-1]], "tile": TILE, "off_road_m": off_m,
           "noise_exr": noise_exr, "bands": {}}
    for name, kinds in per_band.items():
        out["bands"][name] = {kind: summary(np.concatenate(r), np.concatenate(o)) for kind, (r, o) in kinds.items()}
    if noise_square is not None:  # the noise pair as if it were motion: its tiles' RMS change, unsubtracted
        road, off = bands["wind road"]
        first, _ = read_exr(frame_path(pattern, pairs[0]))
        other, _ = read_exr(noise_exr)
        noise = (log_luminance(other) - log_luminance(first)) ** 2
        rms = [np.sqrt(tile_values(noise, mask, np.nanmean)[0]) for mask in pixel_classes(first["tree.id"], road, off)]
        out["bands"]["control: two seeds of one frame"] = {"luminance": summary(*rms)}
    if map_path:
        write_map(map_path, vector_map / len(pairs), frame_path(pattern, pairs[0]))
    return out


def write_map(path: str, tile_speed: np.ndarray, exr) -> None:
    """The mean motion of each tile (px a frame) as a PNG beside the first frame, for the eye."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from clsway.render.preview import preview_frame
    image = preview_frame(exr)
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.2))
    axes[0].imshow(image)
    axes[0].set_title("frame")
    shown = axes[1].imshow(tile_speed, cmap="magma", vmin=0, vmax=max(float(np.percentile(tile_speed, 99)), 1e-3))
    axes[1].set_title(f"motion vectors, median of each {TILE}x{TILE} tile (px a frame)")
    fig.colorbar(shown, ax=axes[1], fraction=0.03)
    for ax in axes:
        ax.set_axis_off()
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("--cache", required=True)
    parser.add_argument("--exr", required=True)
    parser.add_argument("--noise-exr", default=None)
    parser.add_argument("--frames", default=None, help="frame range of the first frames of the pairs (default: all)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--map", default=None)
    parser.add_argument("--off", type=float, default=OFF_M,
                        help="off-road trees stand over this far from the path (m; the default forest has none over 20)")
    parser.add_argument("--shift", type=float, default=SHIFT_M, help="the control band's sideways shift, both ways (m)")
    a = parser.parse_args()
    frames = None
    if a.frames:
        from clsway.frames import parse_frames
        frames = parse_frames(a.frames)
    result = measure(a.scene, a.cache, a.exr, a.noise_exr, frames, a.map, a.shift, a.off)
    text = json.dumps(result, indent=1)
    if a.json:
        Path(a.json).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
