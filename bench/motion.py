"""The motion a shot shows, per tree by its distance from the wind path: what the wind road issue
(docs/method.md, "Gusts and flutter") is judged by.

    python bench/motion.py SCENE [--frames 1-120] [--cache DIR] [--resolution 1280x720]
                           [--plot out/fronts.png] [--json out/motion.json] [--set wind.speed=8 ...]
                           [--from-cache DIR]

Runs the simulation live (it needs the bones for the petiole gap), every frame of ``--frames``,
or reads the frames a run wrote (``--from-cache``: the same figures, no petiole gap; the cache's
16-bit positions add about 0.2% to the leaf strain: corridor p99 3.25% against 3.07% live);
with ``--cache`` it also writes the frames there, as ``clsway simulate`` would (the same bytes:
render from it). Per band of distance from the first wind path (trunk to path spline, across it):

* ``lean_cm``: the crown's mean offset (the mean of its leaves' offsets from rest, over the
  frames); ``crown_sway_cm``: the RMS of that mean offset about its mean (the crown's sway as a
  whole, flutter averaged out), with both in pixels at the scene's camera at ``--resolution``;
* ``leaf_speed_m_s``: RMS speed of the leaf vertices between frames (x fps);
  ``flutter_speed_m_s``: the same of each leaf's tip row against its petiole row (the leaf's own
  motion, the crown's taken off); ``flutter_hz``: the median frequency of that motion's spectrum
  and the share of its power in 1-6 Hz (road band);
* ``push``: the tree's wind push (sum of |F_big| over its voxel particles, m/s^2), its mean and
  its RMS about the mean over the mean;
and for the whole forest every frame: leaf edge strain (p99, max), petiole gap (max, mm) and the
largest move of a branch vertex within 10 cm of the ground (the trunk's ring, mm). The gust
fronts: each road tree's push series against the first road tree's, lag of the peak of their
cross-correlation against arc length along the path, the front speed fitted (m/s).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import clsway
from bench.road import OFF_M, ROAD_M, first_path, tree_distances
from clsway.cache import CacheWriter
from clsway.frames import as_frame_list
from clsway.measure import edge_strain, leaf_frames, petiole_gap, triangle_edges

BANDS = [(0.0, ROAD_M), (ROAD_M, 8.0), (8.0, OFF_M), (OFF_M, np.inf)]  # m from the path, across it
ROOTED_HEIGHT = 0.10   # m: branch vertices this close to the ground are the trunk's ring
FLUTTER_SAMPLE = 4000  # road leaves whose flutter spectrum is kept


def pixels_per_metre(scene, topology, frame: int, resolution) -> np.ndarray:
    from clsway.camera import framing_points, pose_at
    width, height = resolution
    pose = pose_at(scene.camera, frame, framing_points(topology), width / height)
    focal = width / (2 * np.tan(np.radians(pose.fov) / 2))
    base = topology.tree_transform.reshape(-1, 3, 4)[:, :, 3].astype(np.float64)
    crown = base + [0.0, 0.6 * float(np.ptp(topology.leaf_rest_positions[:, 1])), 0.0]
    return focal / np.linalg.norm(crown - np.asarray(pose.position), axis=1)


def spectrum(series: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies, power) of (n, frames, 3) series: Hann-windowed periodograms, mean over n and axes."""
    x = series - series.mean(axis=1, keepdims=True)
    window = np.hanning(x.shape[1])[None, :, None]
    power = (np.abs(np.fft.rfft(x * window, axis=1)) ** 2).mean(axis=(0, 2))
    return np.fft.rfftfreq(x.shape[1], 1.0 / fps), power


def front_speed(push: np.ndarray, arc: np.ndarray, road: np.ndarray, fps: float, max_lag_s: float = 12.0):
    """Per road tree, the lag (s) at which its push series best matches the first road tree's (the
    one nearest the path's start), and the front speed fitted to arc length against lag (m/s)."""
    trees = np.flatnonzero(road)
    if len(trees) < 2:
        return None
    trees = trees[np.argsort(arc[trees])]
    x = push[:, trees]
    n, lags = len(x), np.arange(0, int(max_lag_s * fps) + 1)
    reference = x[:, 0]

    def pearson(a, b):  # of the overlap alone, so that it stays within [-1, 1]
        a, b = a - a.mean(), b - b.mean()
        return float(np.sum(a * b) / max(np.sqrt(np.sum(a * a) * np.sum(b * b)), 1e-30))

    out = []
    for j, t in enumerate(trees):
        corr = [pearson(reference[: n - k], x[k:, j]) for k in lags if n - k > n // 3]
        best = int(np.argmax(corr))
        out.append({"tree": int(t), "arc_m": round(float(arc[t]), 2), "lag_s": round(float(lags[best] / fps), 3),
                    "correlation": round(float(corr[best]), 3)})
    s = np.array([o["arc_m"] for o in out]) - out[0]["arc_m"]
    lag = np.array([o["lag_s"] for o in out])
    good = np.array([o["correlation"] for o in out]) > 0.3
    speed = float(np.polyfit(lag[good], s[good], 1)[0]) if good.sum() >= 2 and np.ptp(lag[good]) > 0 else None
    return {"trees": out, "front_speed_m_s": None if speed is None else round(speed, 2)}


def with_keys(scene, assignments):
    """The scene with ``section.key=value`` assignments (every wind's key for ``wind.*``), validated."""
    for item in assignments or []:
        name, _, text = item.partition("=")
        section, key = name.split(".", 1)
        value = json.loads(text)
        targets = getattr(scene, section)
        for target in targets if isinstance(targets, list) else [targets]:
            if not hasattr(target, key):
                raise SystemExit(f"--set {item}: no key {name}")
            setattr(target, key, value)
    return scene.validate()


def measure(scene_path: str, frames, cache_dir: str | None, resolution, device=None, assignments=None,
            from_cache: str | None = None):
    scene = with_keys(clsway.load_scene(scene_path), assignments)
    frame_list = sorted(set(int(f) for f in as_frame_list(frames, scene.frame_list)))
    source = None
    if from_cache:  # the frames a run wrote: everything but the petiole gap, which needs the bones
        source = clsway.open_cache(from_cache)
        frame_list = [f for f in frame_list if f in set(source.frames)]
        topo = source.topology
        sim = SimpleNamespace(topology=topo)
        if len(source.tile_manifests) != 1:
            raise SystemExit(f"--from-cache {from_cache}: a cache of {len(source.tile_manifests)} tiles; this reads one-tile caches")
        particle_tree = np.repeat(np.arange(topo.tree_count), source.tile_manifests[0]["tree_particles"])
    else:
        sim = clsway.Simulation(scene, device=device)
        topo = sim.topology
        particle_tree = sim.build.particles.element_tree
    fps = scene.time.fps
    writer = None
    if cache_dir and source is None:
        writer = CacheWriter(cache_dir, scene.hash(), scene.scene.name,
                             info={"fps": fps, "substeps": scene.time.substeps, "trees": scene.forest.count})
        writer.write_topology(topo, {"device": sim.backend.description, "halo_trees": 0,
                                     "tree_particles": np.diff(sim.build.particles.tree_start).tolist(),
                                     "leaf_vertices": len(topo.leaf_rest_positions),
                                     "branch_vertices": len(topo.branch_rest_positions)})
    T = topo.tree_count
    tree, rest = topo.leaf_vertex_tree, topo.leaf_rest_positions.astype(np.float64)
    leaves_per_tree = np.bincount(tree, minlength=T)
    path = first_path(scene)
    distance, arc = tree_distances(path, topo) if path is not None else (None, None)
    road = distance < ROAD_M if distance is not None else np.zeros(T, bool)
    petiole, _, tip = leaf_frames(sim)
    leaf_tree = tree[petiole[:, 0]]
    road_leaves = np.flatnonzero(road[leaf_tree])
    rng = np.random.default_rng(0)
    sample = np.sort(rng.choice(road_leaves, min(FLUTTER_SAMPLE, len(road_leaves)), replace=False)) \
        if len(road_leaves) else np.flatnonzero(leaf_tree == 0)[:FLUTTER_SAMPLE]
    edges = triangle_edges(topo)
    branch_rest = topo.branch_rest_positions.astype(np.float64)
    base_y = topo.tree_transform.reshape(-1, 3, 4)[:, 1, 3][topo.branch_vertex_tree]
    ring = np.flatnonzero(branch_rest[:, 1] - base_y < ROOTED_HEIGHT)
    # screen motion of a sample of each band's leaf vertices, frame to frame, at the camera
    from clsway.render.camera import project

    from clsway.camera import framing_points, pose_at
    width, height = resolution
    vertex_band = np.full(len(rest), -1)
    if distance is not None:
        for k, (lo, hi) in enumerate(BANDS):
            vertex_band[np.isin(tree, np.flatnonzero((distance >= lo) & (distance < hi)))] = k
    else:
        vertex_band[:] = 0
    pick = np.concatenate([rng.choice(np.flatnonzero(vertex_band == k), min(20000, int((vertex_band == k).sum())), replace=False)
                           for k in range(len(BANDS)) if (vertex_band == k).any()])
    points = framing_points(topo)
    screen_motion = {k: [] for k in range(len(BANDS))}
    previous_screen = None
    centroid, push, rel_series = [], [], []
    speed2 = np.zeros(T)
    flutter2 = np.zeros(T)
    strain_p99, strain_max, gap_max, ring_max = [], [], [], []
    previous = previous_rel = None
    pairs = 0
    started = time.perf_counter()
    for frame in (sim.run(frame_list) if source is None else (source.frame(f) for f in frame_list)):
        if writer is not None:
            writer.write_frame(frame)
        x = frame.leaf_positions.astype(np.float64)
        centroid.append(np.stack([np.bincount(tree, (x - rest)[:, k], T) for k in range(3)], 1) / leaves_per_tree[:, None])
        pose = pose_at(scene.camera, frame.index, points, width / height)
        screen, _ = project(x[pick], pose.world_to_ndc(width, height), width, height)
        if previous_screen is not None:
            moved = np.linalg.norm(screen - previous_screen, axis=1)
            for k in screen_motion:
                screen_motion[k].append(moved[vertex_band[pick] == k])
        previous_screen = screen
        rel = x[tip].mean(1) - x[petiole].mean(1)
        rel_series.append(rel[sample].astype(np.float32))
        if previous is not None:
            speed2 += np.bincount(tree, ((x - previous) ** 2).sum(1), T) * fps * fps
            flutter2 += np.bincount(leaf_tree, ((rel - previous_rel) ** 2).sum(1), T) * fps * fps
            pairs += 1
        previous, previous_rel = x, rel
        force = frame.particle_wind_force
        push.append(np.bincount(particle_tree, force, T) if force is not None else np.zeros(T))
        strain = edge_strain(topo, x, edges)
        strain_p99.append(float(np.percentile(strain, 99)))
        strain_max.append(float(strain.max()))
        if source is None:
            gap_max.append(float(petiole_gap(sim, frame.leaf_positions).max()))
        ring_max.append(float(np.linalg.norm(frame.branch_positions[ring] - branch_rest[ring], axis=1).max())
                        if len(ring) else 0.0)
    seconds = time.perf_counter() - started
    centroid, push = np.array(centroid), np.array(push)
    mean = centroid.mean(0)
    lean = np.linalg.norm(mean, axis=1)
    sway = np.sqrt(((centroid - mean) ** 2).sum(2).mean(0))
    leaf_speed = np.sqrt(speed2 / max(pairs, 1) / leaves_per_tree)
    leaves_of_tree = np.bincount(leaf_tree, minlength=T)
    flutter_speed = np.sqrt(flutter2 / max(pairs, 1) / np.maximum(leaves_of_tree, 1))
    push_mean = push.mean(0)
    push_rms = push.std(0) / np.maximum(push_mean, 1e-12)
    px = pixels_per_metre(scene, topo, frame_list[len(frame_list) // 2], resolution)
    freq, power = spectrum(np.array(rel_series).transpose(1, 0, 2), fps)
    band = (freq >= 1.0) & (freq <= 6.0)
    cumulative = np.cumsum(power[1:])
    median_hz = float(freq[1:][np.searchsorted(cumulative, 0.5 * cumulative[-1])]) if cumulative[-1] > 0 else 0.0
    bands = []
    for lo, hi in BANDS if distance is not None else [(0.0, np.inf)]:
        s = (distance >= lo) & (distance < hi) if distance is not None else np.ones(T, bool)
        if not s.any():
            continue
        k_band = [k for k, b in enumerate(BANDS) if b == (lo, hi)][0] if distance is not None else 0
        moved = np.concatenate(screen_motion[k_band]) if screen_motion.get(k_band) else np.zeros(1)
        bands.append({"leaf_px_per_frame_median": round(float(np.median(moved)), 3),
                      "leaf_px_per_frame_p90": round(float(np.percentile(moved, 90)), 3),"from_m": lo, "to_m": None if np.isinf(hi) else hi, "trees": int(s.sum()),
                      "lean_cm": round(100 * float(lean[s].mean()), 2),
                      "crown_sway_cm": round(100 * float(sway[s].mean()), 2),
                      "sway_over_lean": round(float(sway[s].mean() / max(lean[s].mean(), 1e-9)), 2),
                      "lean_px": round(float((lean * px)[s].mean()), 2),
                      "crown_sway_px": round(float((sway * px)[s].mean()), 2),
                      "leaf_speed_m_s": round(float(np.sqrt((leaf_speed[s] ** 2).mean())), 3),
                      "flutter_speed_m_s": round(float(np.sqrt((flutter_speed[s] ** 2).mean())), 3),
                      "push_mean": round(float(push_mean[s].mean()), 1),
                      "push_rms_over_mean": round(float(push_rms[s][push_mean[s] > 0].mean()), 3)
                      if (push_mean[s] > 0).any() else 0.0})
    out = {"scene": scene_path, "frames": [frame_list[0], frame_list[-1]], "seconds": round(seconds, 1),
           "resolution": f"{resolution[0]}x{resolution[1]}", "bands": bands,
           "road_flutter": {"median_hz": round(median_hz, 2),
                            "share_1_6_hz": round(float(power[band].sum() / max(power[1:].sum(), 1e-30)), 3),
                            "leaves": len(sample)},
           "strain_p99_max_over_frames": round(max(strain_p99), 4), "strain_max": round(max(strain_max), 4),
           "petiole_gap_max_mm": round(1000 * max(gap_max), 3) if gap_max else None, "trunk_ring_max_mm": round(1000 * max(ring_max), 3)}
    out["fronts"] = front_speed(push, arc, road, fps) if distance is not None else None
    out["_series"] = {"push": push, "arc": arc, "road": road, "distance": distance, "freq": freq, "power": power}
    return out


def plot(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    series = result["_series"]
    fronts = result["fronts"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    push, road, arc = series["push"], series["road"], series["arc"]
    frames = np.arange(result["frames"][0], result["frames"][0] + len(push))
    order = np.flatnonzero(road)[np.argsort(arc[road])]
    for j, t in enumerate(order):
        axes[0].plot(frames, push[:, t] / max(push[:, t].mean(), 1e-9) + 2 * j, lw=1)
    axes[0].set_xlabel("frame")
    axes[0].set_ylabel("push / its mean (offset by tree, upwind first)")
    axes[0].set_title("road trees' wind push")
    if fronts:
        lag = np.array([o["lag_s"] for o in fronts["trees"]])
        s = np.array([o["arc_m"] for o in fronts["trees"]])
        axes[1].plot(lag, s, "o")
        if fronts["front_speed_m_s"]:
            t = np.linspace(0, lag.max() if lag.max() > 0 else 1, 10)
            axes[1].plot(t, s[0] + fronts["front_speed_m_s"] * t, "-",
                         label=f"fit: {fronts['front_speed_m_s']} m/s")
            axes[1].legend()
        axes[1].set_xlabel("lag of the push behind the first road tree's (s)")
        axes[1].set_ylabel("arc length along the path (m)")
        axes[1].set_title("gust fronts travel along the road")
    axes[2].loglog(series["freq"][1:], series["power"][1:])
    axes[2].axvspan(1, 6, alpha=0.15)
    axes[2].set_xlabel("Hz")
    axes[2].set_title("road leaves: tip against petiole, spectrum")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("--frames", default="1-120")
    parser.add_argument("--cache", default=None)
    parser.add_argument("--resolution", default="1280x720")
    parser.add_argument("--device", default=None)
    parser.add_argument("--plot", default=None)
    parser.add_argument("--json", default=None)
    parser.add_argument("--from-cache", default=None, metavar="DIR",
                        help="measure the frames a run wrote in DIR instead of simulating (no petiole gap)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=JSON",
                        help="change a key before the run, e.g. --set wind.speed=8 (every wind's)")
    a = parser.parse_args()
    result = measure(a.scene, a.frames, a.cache, tuple(int(v) for v in a.resolution.split("x")), a.device, a.set, a.from_cache)
    series = result.pop("_series")
    text = json.dumps(result, indent=1)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text)
    print(text)
    if a.plot:
        plot({**result, "_series": series}, a.plot)


if __name__ == "__main__":
    main()
