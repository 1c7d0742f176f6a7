"""A start that cannot explode (docs/method.md, "The start"): every shipped scene, crossed with
the keys a user may turn at the start, simulated for 96 frames from its start as `clsway simulate`
would; a row per run with the watchdog's verdict and the leaf strain.

    python bench/stability.py [SCENE ...] [--frames 96] [--trees 3] [--corners] [--json out/stability.json]

The cross: ``time.wind_in`` 0 and the scene's own, ``lattice.settle_iterations`` 0 and the
scene's own, and where the scene has a wind, every wind's ``gust`` 0 / 0.25 / 0.9 (its bound) and
``speed`` 2 / 6 / 12 m/s. ``--trees N``: a scene of more trees than N simulates N of them, those
the first wind reaches first (and one it does not, where there is one): a tree's motion is its own
(nothing but the frame's contacts, which never feed back, couples two trees), so a subset shows
whether each of its trees runs away, at a fraction of the cost. 0: every tree.
A run passes with no watchdog trip and a leaf strain p99 of at most 5% in every frame.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from clsway.measure import start_stability, start_variants  # noqa: E402
from clsway.scene import load_scene  # noqa: E402

STRAIN_P99_LIMIT = 0.05


def sample_trees(scene, count: int):
    """Forest indices of ``count`` trees: the first wind's reached trees first, one unreached; None: all."""
    from clsway.plan import forest_plan, wind_plan
    plan = forest_plan(scene)
    total = len(plan["trees"])
    if count <= 0 or total <= count:
        return None
    reached = wind_plan(scene, plan["trees"])[0]["reached"] if scene.wind else []
    others = [t for t in range(total) if t not in set(reached)]
    picked = list(reached[:count - 1 if others else count]) + others[:1]
    picked += [t for t in range(total) if t not in picked][:count - len(picked)]
    return sorted(picked)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*", default=sorted(str(p) for p in (ROOT / "scenes").glob("*.toml")))
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--trees", type=int, default=3, help="trees simulated of a larger scene (0: all)")
    parser.add_argument("--corners", action="store_true", help="no wind-in, the wind at its weakest and strongest only")
    parser.add_argument("--json", help="write the rows here too")
    args = parser.parse_args()
    rows = []
    print("| scene | trees | wind_in s | settle it. | gust | speed m/s | tripped | strain p99 max (frame) | lattice / leaf max m/s | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in args.scenes:
        base = load_scene(path)
        trees = sample_trees(base, args.trees)
        for label, scene in start_variants(base, args.corners):
            r = start_stability(scene, args.frames, trees)
            ok = r["tripped"] is None and r["strain_p99"] <= STRAIN_P99_LIMIT and r["frames"] == args.frames
            rows.append({"scene": Path(path).stem, "tree_indices": trees, **label, **r, "ok": ok})
            show = lambda v: "-" if v is None else f"{v:g}"
            print(f"| {Path(path).stem} | {r['trees']} | {show(label['wind_in'])} | {label['settle_iterations']} | "
                  f"{show(label['gust'])} | {show(label['speed'])} | {r['tripped'] or 'no'} | "
                  f"{100 * r['strain_p99']:.2f}% ({r['strain_frame']}) | {r['max_speed_lattice']:.2f} / "
                  f"{r['max_speed_leaves']:.2f} | {r['seconds']:g} |", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=1))
    bad = [r for r in rows if not r["ok"]]
    print(f"{len(rows) - len(bad)} of {len(rows)} runs passed (no trip, strain p99 <= {100 * STRAIN_P99_LIMIT:g}%)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
