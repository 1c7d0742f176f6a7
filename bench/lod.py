"""One tree's motion at each level of detail (clsway.lod): the same tree, noise and wind, with its
lattice at h, 2h and 4h (level 2 also carries the leaves on their twigs, as every coarser level does).

    python bench/lod.py [--frames 96] [--wind] [--seed N] [--preset broadleaf|conifer] [--plot docs/lod_motion.png]

A level is forced by pointing the camera away from the tree (a tree outside the view takes
``lod.max_level``). Prints per level: voxel particles, seconds a frame, RMS leaf and branch
displacement from rest, p99 per-frame leaf motion, each against level 0's.
"""
import argparse
import time
from pathlib import Path

import numpy as np

import clsway
from clsway.scene import CameraKey, CameraSpec, LodSpec, WindSpec, WindStageSpec

ROOT = Path(__file__).resolve().parent.parent


def scene(level: int, frames: int, wind: bool, seed: int = 1, preset: str = "broadleaf"):
    s = clsway.load_scene(ROOT / "scenes" / "single_tree.toml")
    s.time.frames = f"1-{frames}"
    s.scene.seed, s.trees[0].preset = seed, preset
    if wind:  # the paper's road, through the crown (stage 1 and its splits)
        s.wind = [WindSpec(points=[(-30, 6, 0), (30, 6, 0)], speed=6.0, stages=[
            WindStageSpec(births=200, cone=3.0, lifetime=25.0),
            WindStageSpec(births=2, split_age=0.5, cone=10.0, lifetime=8.0)])]
    if level:
        s.lod = LodSpec(enabled=True, max_level=level)
        s.camera = CameraSpec(keys=[CameraKey(frame=1, position=(0.0, 5.0, 60.0), target=(0.0, 5.0, 120.0))])
    return s.validate()


def measure(level: int, frames: int, wind: bool, seed: int, preset: str) -> dict:
    sim = clsway.Simulation(scene(level, frames, wind, seed, preset))
    assert int(sim.build.tree_level[0]) == level, sim.build.tree_level
    leaf_rest = sim.topology.leaf_rest_positions.astype(np.float64)
    branch_rest = sim.topology.branch_rest_positions.astype(np.float64)
    leaf, branch, seconds = [], [], []
    for frame in sim.run(range(1, frames + 1)):
        leaf.append(frame.leaf_positions - leaf_rest)
        branch.append(frame.branch_positions - branch_rest)
        seconds.append(frame.stats["seconds"])
    leaf, branch = np.array(leaf), np.array(branch)
    step = np.linalg.norm(np.diff(leaf, axis=0), axis=2)
    return {"level": level, "particles": sim.dims["particles"], "seconds": float(np.median(seconds)),
            "leaf_rms": float(np.sqrt((leaf ** 2).sum(2).mean())), "branch_rms": float(np.sqrt((branch ** 2).sum(2).mean())),
            "leaf_p99_step": float(np.percentile(step, 99)), "leaf": leaf, "branch": branch}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=96)
    ap.add_argument("--wind", action="store_true", help="a wind road through the crown")
    ap.add_argument("--seed", type=int, default=1, help="scene.seed (another tree and another noise)")
    ap.add_argument("--preset", default="broadleaf", choices=("broadleaf", "conifer"))
    ap.add_argument("--plot", type=Path, help="PNG: one crown-top leaf vertex and one branch tip at each level")
    a = ap.parse_args()
    runs = [measure(level, a.frames, a.wind, a.seed, a.preset) for level in (0, 1, 2)]
    base = runs[0]
    print(f"{'level':>5} {'particles':>9} {'s/frame':>8} {'leaf RMS m':>10} {'ratio':>6} {'branch RMS m':>12} {'ratio':>6} "
          f"{'leaf p99/frame m':>16} {'ratio':>6}")
    for r in runs:
        print(f"{r['level']:>5} {r['particles']:>9} {r['seconds']:>8.3f} {r['leaf_rms']:>10.4f} {r['leaf_rms'] / base['leaf_rms']:>6.2f} "
              f"{r['branch_rms']:>12.4f} {r['branch_rms'] / base['branch_rms']:>6.2f} {r['leaf_p99_step']:>16.5f} "
              f"{r['leaf_p99_step'] / base['leaf_p99_step']:>6.2f}")
    if a.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        sim = clsway.Simulation(scene(0, 1, False, a.seed, a.preset))
        top_leaf = int(np.argmax(sim.topology.leaf_rest_positions[:, 1]))
        tip = int(np.argmax(sim.topology.branch_rest_positions[:, 1]))
        t = np.arange(1, a.frames + 1) / 24.0
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for r in runs:
            axes[0].plot(t, r["leaf"][:, top_leaf, 0] * 100, label=f"level {r['level']} ({r['particles']:,} particles)")
            axes[1].plot(t, r["branch"][:, tip, 0] * 100, label=f"level {r['level']}")
        axes[0].set_ylabel("crown-top leaf vertex, x (cm)")
        axes[1].set_ylabel("highest branch vertex, x (cm)")
        axes[1].set_xlabel("time (s)")
        axes[0].legend(fontsize=8)
        fig.suptitle(f"one tree at each level of detail ({'wind road through the crown' if a.wind else 'small sway'})")
        fig.tight_layout()
        fig.savefig(a.plot, dpi=90)
        print(f"wrote {a.plot}")


if __name__ == "__main__":
    main()
