"""What the leaves look like over a run, frame by frame: edge strain over every leaf triangle
edge (p50, p99, max), the petiole-to-twig gap, flutter (bend and twist about the petiole, RMS
over frames and averaged over leaves), leaf speed and displacement, and the start-up ratios
(frame 1 against the steady state, frames 100 and on).

    python bench/leaves.py scenes/single_tree.toml [--frames 120] [--fidelity paper] [--preroll S] [--json]
"""
import argparse
import json
import sys
import time

import numpy as np

import clsway
from clsway import measure


def run(scene_path, frames: int, fidelity=None, preroll=None, device=None) -> dict:
    scene = clsway.load_scene(scene_path)
    if fidelity:
        scene.scene.fidelity = fidelity
    if preroll is not None:
        scene.time.preroll = preroll
    sim = clsway.Simulation(scene, device=device)
    edges = measure.triangle_edges(sim.topology)
    rows = measure.leaf_frames(sim)
    rest = sim.topology.leaf_rest_positions
    per_frame, bends, twists = [], [], []
    started = time.perf_counter()
    for frame in sim.run(range(1, frames + 1)):
        strain = measure.edge_strain(sim.topology, frame.leaf_positions, edges)
        bend, twist = measure.flutter_angles(sim, frame.leaf_positions, rows)
        bends.append(bend)
        twists.append(twist)
        moved = np.linalg.norm(frame.leaf_positions - rest, axis=1)
        speed = np.linalg.norm(sim.state.host("leaf_vertex_vel"), axis=1)
        per_frame.append({"frame": frame.index, "strain_p50": float(np.percentile(strain, 50)),
                          "strain_p99": float(np.percentile(strain, 99)), "strain_max": float(strain.max()),
                          "petiole_gap_max_m": float(measure.petiole_gap(sim, frame.leaf_positions).max()),
                          "rms_displacement_m": float(np.sqrt((moved ** 2).mean())),
                          "rms_speed_m_s": float(np.sqrt((speed ** 2).mean()))})
    seconds = time.perf_counter() - started
    bends, twists = np.array(bends), np.array(twists)
    steady = [f for f in per_frame if f["frame"] >= 100] or per_frame[len(per_frame) // 2:]
    steady_index = per_frame.index(steady[0])
    mean = lambda key, fs: float(np.mean([f[key] for f in fs]))
    first = per_frame[0]
    return {
        "scene": str(scene_path), "fidelity": scene.scene.fidelity, "frames": frames, "preroll_s": scene.time.preroll,
        "seconds_per_frame": round(seconds / frames, 3), "leaf_substeps": sim.params.leaf_substeps,
        "strain_p50_max": max(f["strain_p50"] for f in per_frame), "strain_p99_max": max(f["strain_p99"] for f in per_frame),
        "strain_max": max(f["strain_max"] for f in per_frame),
        "petiole_gap_max_m": max(f["petiole_gap_max_m"] for f in per_frame),
        "flutter_bend_rms_deg": float(np.degrees(np.sqrt((bends ** 2).mean(0)).mean())),
        "flutter_twist_rms_deg": float(np.degrees(np.sqrt((twists ** 2).mean(0)).mean())),
        # the same over the steady frames only (the start-up transient left out)
        "flutter_bend_rms_deg_steady": float(np.degrees(np.sqrt((bends[steady_index:] ** 2).mean(0)).mean())),
        "flutter_twist_rms_deg_steady": float(np.degrees(np.sqrt((twists[steady_index:] ** 2).mean(0)).mean())),
        "startup": {k: round(first[k] / mean(k, steady), 3) for k in ("rms_displacement_m", "rms_speed_m_s", "strain_p99")},
        "steady_from_frame": steady[0]["frame"],
        "per_frame": per_frame,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--fidelity", default=None)
    ap.add_argument("--preroll", type=float, default=None)
    ap.add_argument("--device", default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = run(a.scene, a.frames, a.fidelity, a.preroll, a.device)
    if a.json:
        print(json.dumps(r))
        return
    r = {k: v for k, v in r.items() if k != "per_frame"}
    json.dump(r, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
