"""What a tile of a big forest needs, from the build alone (no device, nothing simulated): per
tile its own and halo trees, voxel particles, wind cells and the device memory estimate from
the field declarations, against the whole forest's. The forest is the scene's, scaled to
``--count`` trees at the same density (the area grows with the count).

    python bench/tiles.py scenes/paper_forest.toml --count 2000 --tiles 1,2,4,8
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from clsway.build import Build, memory_estimate  # noqa: E402
from clsway.scene import load_scene  # noqa: E402
from clsway.tiles import TileSpec  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--tiles", default="1,2,4,8")
    ap.add_argument("--contacts", action="store_true", help="contacts on (halos of two rings)")
    args = ap.parse_args()
    scene = load_scene(args.scene)
    grow = math.sqrt(args.count / scene.forest.count)
    forest = replace(scene.forest, count=args.count, area=[a * grow for a in scene.forest.area])
    scene = replace(scene, forest=forest, contacts=replace(scene.contacts, enabled=args.contacts)).validate()
    print(f"{args.count} trees in {forest.area[0]:.0f} x {forest.area[1]:.0f} m, contacts {'on' if args.contacts else 'off'}")
    print("| tiles | tile | own trees | halo trees | voxel particles | wind cells | device memory GiB | build s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in (int(x) for x in args.tiles.split(",")):
        for k in sorted({1, n}):  # the first and the last tile: the partition's extremes
            started = time.perf_counter()
            b = Build(scene, TileSpec(k, n))
            dims = b.dims()
            gib = sum(memory_estimate(dims).values()) / 2**30
            own = int(b.tree_output.sum())
            print(f"| {n} | {k} | {own} | {len(b.tree_global) - own} | {dims['particles']:,} | {dims['cells']:,} | "
                  f"{gib:.2f} | {time.perf_counter() - started:.1f} |", flush=True)


if __name__ == "__main__":
    main()
