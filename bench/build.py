"""Build time of a forest (trees, lattices, device upload) for several tree counts.

    python bench/build.py [--trees 1,10,200]
"""
import argparse
import json
import resource
import time

import clsway
import clsway.forest

parser = argparse.ArgumentParser()
parser.add_argument("--trees", default="1,200")
parser.add_argument("--json", action="store_true")
args = parser.parse_args()
rows = []
for n in map(int, args.trees.split(",")):
    side = max(20.0, (n * 6.0 ** 2 * 2.2) ** 0.5)
    scene = clsway.Scene(forest=clsway.ForestSpec(count=n, area=(side, side), min_spacing=6.0),
                         trees=[clsway.TreeSpec(preset="broadleaf", variants=2), clsway.TreeSpec(preset="conifer")]).validate()
    clsway.forest.clear_template_cache()  # each count pays for its own trees
    t = time.perf_counter()
    sim = clsway.Simulation(scene)
    total = time.perf_counter() - t
    rows.append({"trees": n, "seconds": round(total, 2), **sim.stats["build_seconds"],
                 "leaf_vertices": sim.dims["leaf_vertices"], "branch_vertices": sim.dims["branch_vertices"],
                 "voxel_particles": sim.dims["particles"],
                 "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024})
    del sim
    if not args.json:
        r = rows[-1]
        print(f"{n:4d} trees: {r['seconds']:6.2f} s (trees {r['trees']:.2f}, lattices {r['lattices']:.2f}, upload {r['upload']:.2f}); "
              f"{r['leaf_vertices']:,} leaf vertices, {r['branch_vertices']:,} branch vertices, "
              f"{r['voxel_particles']:,} voxel particles; peak RSS {r['peak_rss_mb']} MB")
if args.json:
    print(json.dumps(rows))
