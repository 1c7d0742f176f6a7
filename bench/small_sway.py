"""Small-sway measurements on scenes/single_tree.toml, in both fidelity modes.

    python bench/small_sway.py [--frames 300] [--plot out/small_sway.png] [--json]

Prints per mode: leaf edge strain (p99 over structural springs and sampled frames), bone length
change (max), petiole-to-twig gap (max), RMS leaf displacement of the inner and outer half of the
crown and their ratio, max speeds, and the time per frame; then the noise slopes.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np

import clsway
from clsway.stages.noise import noise_series, spectrum_slope
from clsway.trees.template import SPRING_STRUCTURAL

ROOT = Path(__file__).resolve().parent.parent


def measure(fidelity: str, frames: int, sample_every: int = 5, gust: float = 0.0):
    scene = clsway.load_scene(ROOT / "scenes" / "single_tree.toml")
    scene.scene.fidelity = fidelity
    scene.noise.gust_amplitude = gust
    sim = clsway.Simulation(scene)
    template = sim.build.forest.templates[sim.build.forest.tree_template[0]]
    rest = sim.topology.leaf_rest_positions.astype(np.float64)
    pairs = template.spring_pair[template.spring_kind == SPRING_STRUCTURAL]
    rest_len = np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1)
    head0, tail0 = sim.model.host("bone_rest_head"), sim.model.host("bone_rest_tail")
    len0 = np.linalg.norm(tail0 - head0, axis=1)
    petiole = np.flatnonzero(template.leaf_vertex_petiole == 1)
    leaf_of = template.leaf_vertex_leaf
    pet_bone = template.leaf_bone[leaf_of[petiole]]
    centroid = np.array([rest[template.leaf_vertex_start[i]:template.leaf_vertex_start[i + 1]].mean(0)
                         for i in range(template.leaf_count)])
    crown_centre = centroid.mean(0)
    radial = np.linalg.norm(centroid - crown_centre, axis=1)
    inner_leaf = radial <= np.median(radial)
    inner_vertex = inner_leaf[leaf_of]
    strains, bone_change, gaps, sq = [], 0.0, 0.0, np.zeros(len(rest))
    samples = 0
    traces = []
    trace_ids = np.linspace(0, template.leaf_count - 1, 24).astype(int)
    tips = template.leaf_vertex_start[trace_ids + 1] - 1
    started = time.perf_counter()
    max_speed = {"lattice": 0.0, "leaves": 0.0}
    for frame in sim.run(range(1, frames + 1)):
        traces.append(frame.leaf_positions[tips])
        for k in max_speed:
            max_speed[k] = max(max_speed[k], frame.stats[f"max_speed_{k}"])
        if frame.index % sample_every:
            continue
        p = frame.leaf_positions.astype(np.float64)
        strains.append(np.abs(np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) / rest_len - 1))
        tip, head = sim.state.host("tip_pos"), sim.state.host("bone_head")
        bone_change = max(bone_change, float(np.abs(np.linalg.norm(tip - head, axis=1) / len0 - 1).max()))
        M = sim.state.host("bone_matrix").reshape(-1, 3, 4).astype(np.float64)
        target = np.einsum("nij,nj->ni", M[pet_bone][:, :, :3], rest[petiole]) + M[pet_bone][:, :, 3]
        gaps = max(gaps, float(np.linalg.norm(p[petiole] - target, axis=1).max()))
        sq += np.sum((p - rest) ** 2, axis=1)
        samples += 1
    seconds = (time.perf_counter() - started) / frames
    rms_inner = float(np.sqrt(sq[inner_vertex].mean() / samples))
    rms_outer = float(np.sqrt(sq[~inner_vertex].mean() / samples))
    return {
        "fidelity": fidelity, "frames": frames, "gust_amplitude": gust,
        "leaf_strain_p99": float(np.percentile(np.concatenate(strains), 99)),
        "bone_length_change_max": bone_change,
        "petiole_gap_max_m": gaps,
        "rms_inner_m": rms_inner, "rms_outer_m": rms_outer, "inner_over_outer": rms_inner / rms_outer,
        "max_speed_lattice": max_speed["lattice"], "max_speed_leaves": max_speed["leaves"],
        "seconds_per_frame": seconds, "leaf_substeps": sim.params.leaf_substeps,
        "traces": np.array(traces), "rest_tips": rest[tips],
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--gust", type=float, default=0.0, help="noise.gust_amplitude (m/s^2) for both modes")
    args = ap.parse_args()
    results = [measure(f, args.frames, gust=args.gust) for f in ("improved", "paper")]
    slopes = {}
    for beta in (0.0, 1.0, 2.0, 2.5, 3.0):
        s = noise_series(beta, 2 ** 14, 24, seed=1)  # the default scene's noise: 24 Hz, band to 4.8 Hz
        slopes[beta] = spectrum_slope(s, 1 / 24, 0.048, 4.8)[0]
    if args.json:
        print(json.dumps({"modes": [{k: v for k, v in r.items() if k not in ("traces", "rest_tips")} for r in results],
                          "noise_slopes": slopes}))
    else:
        for r in results:
            print(f"{r['fidelity']:8s} gust {r['gust_amplitude']:g}: leaf strain p99 {r['leaf_strain_p99']:.4f}, bone length change max "
                  f"{r['bone_length_change_max']:.2e}, petiole gap max {r['petiole_gap_max_m'] * 100:.2f} cm, "
                  f"RMS leaf displacement inner {r['rms_inner_m'] * 100:.2f} cm / outer {r['rms_outer_m'] * 100:.2f} cm "
                  f"(ratio {r['inner_over_outer']:.2f}), max speed lattice {r['max_speed_lattice']:.2f} m/s leaves "
                  f"{r['max_speed_leaves']:.2f} m/s, {r['seconds_per_frame'] * 1000:.0f} ms/frame "
                  f"({r['leaf_substeps']} leaf substeps)")
        print("noise slopes (fit 0.05-5 Hz): " + ", ".join(f"beta {b}: {s:.3f}" for b, s in slopes.items()))
    if args.plot:
        plot(results, args.plot)


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    for col, r in enumerate(results):
        d = r["traces"] - r["rest_tips"][None]
        t = np.arange(len(d)) / 24.0
        ax = axes[0, col]
        for k in range(0, d.shape[1], 3):
            ax.plot(t, d[:, k, 0] * 100, lw=0.8)
        ax.set_title(f"{r['fidelity']}: x displacement of 8 leaf tips (cm)")
        ax.set_xlabel("s")
        ax = axes[1, col]
        for k in range(d.shape[1]):
            ax.plot(d[:, k, 0] * 100 + (k % 6) * 6, d[:, k, 2] * 100 + (k // 6) * 6, lw=0.6)
        ax.set_title(f"{r['fidelity']}: 24 leaf-tip paths seen from above (cm, offset grid)")
        ax.set_aspect("equal")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


if __name__ == "__main__":
    main()
