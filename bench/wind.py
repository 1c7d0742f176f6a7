"""Large-sway measurements.

    python bench/wind.py corridor [--frames 300] [--plot out/wind_corridor.png] [--json]
    python bench/wind.py cost [--frames 24]          # forest.toml per frame, with and without wind
    python bench/wind.py pool [--frames 300]         # the paper's emission: pool, drops, cost

corridor: RMS leaf displacement per tree on scenes/wind_corridor.toml, grouped by the tree's
distance from the path (on it: < 3 m; beside; far), and the ratio on-path / the rest.
cost: the same run of scenes/forest.toml with its wind and with the wind removed, side by side.
pool: wind particles alone (no trees), 300 frames of the paper's 3-stage emission.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

import clsway
from clsway.backend import get_backend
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


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["corridor", "cost", "pool"])
    parser.add_argument("--frames", type=int, default=None)
    parser.add_argument("--plot", default=None)
    parser.add_argument("--json", action="store_true")
    a = parser.parse_args()
    if a.what == "corridor":
        result = corridor(a.frames or 300, a.plot)
    elif a.what == "cost":
        result = cost(a.frames or 24)
    else:
        result = pool(a.frames or 300)
    print(json.dumps(result, indent=None if a.json else 1))


if __name__ == "__main__":
    main()
