"""Large-sway measurements.

    python bench/wind.py corridor [--frames 300] [--plot out/wind_corridor.png] [--json]
    python bench/wind.py cost [--frames 24]          # forest.toml per frame, with and without wind
    python bench/wind.py pool [--frames 300]         # the paper's emission: pool, drops, cost
    python bench/wind.py sway SCENE CACHE [--resolution 640x360]  # what a rendered shot can show

corridor: RMS leaf displacement per tree on scenes/wind_corridor.toml, grouped by the tree's
distance from the path (on it: < 3 m; beside; far), and the ratio on-path / the rest.
cost: the same run of scenes/forest.toml with its wind and with the wind removed, side by side.
pool: wind particles alone (no trees), 300 frames of the paper's 3-stage emission.
sway: from a simulated cache, per tree by distance from the first wind path: lean (mean leaf
offset from rest) and sway (RMS about the mean) over frames 100-146, every other one (a shorter
cache: every other frame it holds), and leaf speed over frame pairs (f, f+1), f = 10, 30, ...;
lean and sway also in pixels at the scene's camera, in the middle of those frames, at
--resolution: whether the wind can be seen at all.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

import clsway
from clsway.runtime import get_backend
from clsway.stages import wind
from clsway.stages.wind import plan_winds

ROOT = Path(__file__).resolve().parent.parent


def corridor(frames: int, plot: str | None):
    scene = clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml")
    sim = clsway.Simulation(scene)
    rest, tree = sim.topology.leaf_rest_positions, sim.topology.leaf_vertex_tree
    per_tree = np.bincount(tree)
    square = np.zeros(sim.dims["trees"])
    trunks = sim.build.forest.tree_transform[:, [3, 11]]
    path = sim.wind_plan.paths[0]
    xyz = np.column_stack([trunks[:, 0], np.full(len(trunks), path.points[0, 1]), trunks[:, 1]])
    distance = np.linalg.norm(xyz - path.position(path.closest(xyz)), axis=1)
    series, started = [], time.perf_counter()
    for frame in sim.run(range(1, frames + 1)):
        mean_square = np.bincount(tree, ((frame.leaf_positions - rest) ** 2).sum(1)) / per_tree
        square += mean_square
        series.append(np.sqrt(mean_square))
    seconds = time.perf_counter() - started
    rms = np.sqrt(square / frames)
    on = distance < 3.0
    far = distance > 15.0
    beside = ~on & ~far
    out = {"frames": frames, "seconds": round(seconds, 1), "ms_per_frame": round(1000 * seconds / frames, 1),
           "trees": [{"x": float(t[0]), "z": float(t[1]), "distance_m": round(float(d), 2), "rms_cm": round(100 * float(r), 2)}
                     for t, d, r in zip(trunks, distance, rms)],
           "rms_cm_on_path": round(100 * float(rms[on].mean()), 2),
           "rms_cm_beside": round(100 * float(rms[beside].mean()), 2),
           "rms_cm_far": round(100 * float(rms[far].mean()), 2),
           "ratio_on_path_to_rest": round(float(rms[on].mean() / rms[~on].mean()), 1),
           "last_frame_stats": {k: v for k, v in frame.stats.items() if k.startswith(("wind", "max_speed"))}}
    if plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        series = 100 * np.array(series)
        fig, ax = plt.subplots(figsize=(9, 4))
        for k in range(len(rms)):
            style = "-" if on[k] else (":" if far[k] else "--")
            ax.plot(np.arange(1, frames + 1), series[:, k], style, lw=1)
        ax.set_xlabel("frame")
        ax.set_ylabel("RMS leaf displacement (cm)")
        ax.set_title("wind_corridor: on the path (solid), beside (dashed), far (dotted)")
        Path(plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(plot, dpi=90, bbox_inches="tight")
    return out


def cost(frames: int):
    out = {}
    for label in ("wind", "no wind"):
        scene = clsway.load_scene(ROOT / "scenes" / "forest.toml")
        if label == "no wind":
            scene.wind = []
        sim = clsway.Simulation(scene)
        sim.preroll()
        started = time.perf_counter()
        for _ in sim.run(range(1, frames + 1)):
            pass
        out[label] = round(1000 * (time.perf_counter() - started) / frames, 1)
    out["ratio"] = round(out["wind"] / out["no wind"], 3)
    return {"ms_per_frame": out, "frames": frames}


def pool(frames: int):
    scene = clsway.load_scene(ROOT / "scenes" / "forest.toml")
    backend = get_backend(None)
    dt = scene.dt
    spec = scene.wind[0]
    plan = plan_winds([spec], dt, scene.time.substeps, 0, np.array([[-20.0, 0, -15]]), np.array([[20.0, 14, 15]]),
                      np.array([0.12], np.float32))
    model, params, state = wind.standalone(backend, plan)
    started = time.perf_counter()
    wind.warm_up(model, params, state, plan)
    counts = []
    for step in range(frames * scene.time.substeps):
        wind.emit(model, params, state, plan, step + plan.warmup_steps)
        wind.advance(model, params, state, step + plan.warmup_steps)
        if step % scene.time.substeps == scene.time.substeps - 1 and (step // scene.time.substeps) % 50 == 49:
            snap = wind.snapshot(state, plan)
            counts.append({"frame": step // scene.time.substeps + 1,
                           "alive_per_stage": np.bincount(snap["stage"], minlength=len(spec.stages) + 1)[1:].tolist(),
                           "dropped": snap["dropped"], "orphaned": snap["orphaned"]})
    backend.finish()
    seconds = time.perf_counter() - started
    return {"slots": plan.slot_count, "needed": plan.needed[0], "frames": frames, "warmup_steps": plan.warmup_steps,
            "ms_per_step_emit_advance": round(1000 * seconds / (frames * scene.time.substeps + plan.warmup_steps), 3),
            "samples": counts}


SWAY_FRAMES = range(100, 148, 2)
SPEED_FRAMES = range(10, 240, 20)
SWAY_BANDS = [(0.0, 4.0), (4.0, 8.0), (8.0, 20.0), (20.0, np.inf)]  # m from the path, across it


def sway(scene_path: str, cache_dir: str, resolution: tuple[int, int]):
    from clsway.path import WindPath
    from clsway.camera import framing_points, pose_at
    scene, cache = clsway.load_scene(scene_path), clsway.open_cache(cache_dir)
    topology, fps = cache.topology, scene.time.fps
    tree, rest = topology.leaf_vertex_tree, topology.leaf_rest_positions.astype(np.float64)
    trees = topology.tree_count
    leaves = np.bincount(tree, minlength=trees)
    per_tree = lambda values: np.bincount(tree, values, trees) / leaves
    base = topology.tree_transform.reshape(-1, 3, 4)[:, :, 3].astype(np.float64)
    path = WindPath(np.asarray(scene.wind[0].points, np.float64), scene.wind[0].kind)
    on_ground = lambda x: x * [1.0, 0.0, 1.0]  # distance across the path, whatever its height
    nearest = path.position(path.closest(np.column_stack([base[:, 0], np.full(trees, path.points[0, 1]), base[:, 2]])))
    distance = np.linalg.norm(on_ground(base) - on_ground(nearest), axis=1)
    frames = [f for f in SWAY_FRAMES if f in cache.frames] or cache.frames[1::2]  # short caches: what they hold
    total, square, lean = np.zeros_like(rest), np.zeros(len(rest)), np.zeros(trees)
    for f in frames:
        x = cache.frame(f).leaf_positions.astype(np.float64)
        total += x
        square += (x * x).sum(1)
        lean += per_tree(np.linalg.norm(x - rest, axis=1))
    mean = total / len(frames)
    sway_rms = np.sqrt(per_tree(np.maximum(square / len(frames) - (mean * mean).sum(1), 0.0)))
    lean /= len(frames)
    speed = np.mean([per_tree(np.linalg.norm(cache.frame(f + 1).leaf_positions - cache.frame(f).leaf_positions, axis=1)) * fps
                     for f in SPEED_FRAMES if f + 1 in cache.frames], axis=0)
    width, height = resolution
    pose = pose_at(scene.camera, frames[len(frames) // 2], framing_points(topology), width / height)
    focal = width / (2 * np.tan(np.radians(pose.fov) / 2))
    per_metre = focal / np.linalg.norm(base - np.asarray(pose.position), axis=1)  # px per m across the view
    bands = []
    for lo, hi in SWAY_BANDS:
        s = (distance >= lo) & (distance < hi)
        if s.any():
            bands.append({"from_m": lo, "to_m": None if np.isinf(hi) else hi, "trees": int(s.sum()),
                          "lean_cm": round(100 * float(lean[s].mean()), 2), "sway_rms_cm": round(100 * float(sway_rms[s].mean()), 2),
                          "leaf_speed_cm_s": round(100 * float(speed[s].mean()), 2),
                          "leaf_speed_range_cm_s": [round(100 * float(speed[s].min()), 2), round(100 * float(speed[s].max()), 2)],
                          "lean_px": round(float((lean * per_metre)[s].mean()), 2), "sway_px": round(float((sway_rms * per_metre)[s].mean()), 3)})
    return {"scene": scene_path, "resolution": f"{width}x{height}", "sway_frames": [frames[0], frames[-1]], "bands": bands}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["corridor", "cost", "pool", "sway"])
    parser.add_argument("scene", nargs="?", help="sway: the scene")
    parser.add_argument("cache", nargs="?", help="sway: its simulated cache")
    parser.add_argument("--resolution", default="640x360")
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--plot", default=None)
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    if a.what == "corridor":
        result = corridor(a.frames or 300, a.plot)
    elif a.what == "sway":
        if not (a.scene and a.cache):
            parser.error("sway needs SCENE and CACHE")
        result = sway(a.scene, a.cache, tuple(int(v) for v in a.resolution.split("x")))
    elif a.what == "cost":
        result = cost(a.frames or 24)
    else:
        result = pool(a.frames or 300)
    print(json.dumps(result, indent=None if a.json else 1))


if __name__ == "__main__":
    main()
