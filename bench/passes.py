"""What the compositing passes cost: one frame of the default scene rendered with the AOV sets
without and with motion vectors and Cryptomatte, alternating, the median of --repeats each.

    python bench/passes.py --cache out/forest_cache [--frame 2] [--repeats 2] [--resolution 960x540]

The cache must hold the frame and its two neighbours (`clsway simulate scenes/forest.toml -o
out/forest_cache --frames 1-3`).
"""
import argparse
import json
import statistics
import tempfile
from pathlib import Path

import clsway
from clsway.render import render_sequence

ROOT = Path(__file__).resolve().parent.parent
SETS = {"Z,N,albedo,tree,wind": ["Z", "N", "albedo", "tree", "wind"],
        "+ vectors": ["Z", "N", "albedo", "tree", "wind", "vectors"],
        "+ vectors, crypto (default)": ["Z", "N", "albedo", "tree", "wind", "vectors", "crypto"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", required=True)
    parser.add_argument("--frame", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--resolution", default=None)
    a = parser.parse_args()
    scene = clsway.load_scene(ROOT / "scenes" / "forest.toml")
    resolution = tuple(int(x) for x in a.resolution.split("x")) if a.resolution else None
    runs = {name: [] for name in SETS}
    with tempfile.TemporaryDirectory() as tmp:
        render_sequence(scene, a.cache, f"{tmp}/warm.####.exr", frames=[a.frame], aovs=SETS["+ vectors, crypto (default)"],
                        resolution=resolution, progress=False, log=lambda _: None)  # JIT and caches warm
        for _ in range(a.repeats):
            for name, aovs in SETS.items():
                stats = render_sequence(scene, a.cache, f"{tmp}/{len(aovs)}.####.exr", frames=[a.frame], aovs=aovs,
                                        resolution=resolution, progress=False, log=lambda _: None)
                f = stats.frames[0]
                runs[name].append({k: f[k] for k in ("update", "beauty", "aov", "write")})
    out = {}
    for name, rs in runs.items():
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        med["total"] = sum(med.values())
        out[name] = {k: round(v, 2) for k, v in med.items()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
