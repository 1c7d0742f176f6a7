"""Render cost on the default scene, and side by side on others.

    python bench/render.py [--cache out/forest_cache] [--frames 3] [--memory-frames 50] [--json]
    python bench/render.py --compare scenes/forest.toml=CACHE scenes/paper_forest.toml=CACHE
                           [--resolution 1280x720] [--spp 64] [--frames 2]

``--compare`` renders each scene's first cached frames one after the other in this process (the
build, then per frame the update and the render), and prints a table: build, update, render,
render time per sample and pixel against the first scene's, seconds a frame, peak RSS.

1. At 1280x720 and 64 spp: per frame, the scene update (foliage + vertex upload + Mitsuba's BVH
   rebuild) against the render (beauty + AOV passes), side by side; the update must stay under
   10% of the render.
2. Memory (RSS) over --memory-frames frames at 320x180, 4 spp: it must not grow.
Needs a cache of scenes/forest.toml; without --cache one is simulated into out/bench_render_cache.
"""
import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

import clsway
from clsway.render import render_sequence

ROOT = Path(__file__).resolve().parent.parent


def _peak_rss_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compare(pairs, resolution, spp, frames, as_json):
    rows = []
    for pair in pairs:
        scene_path, cache_dir = pair.split("=", 1)
        scene = clsway.load_scene(scene_path)
        cache = clsway.open_cache(cache_dir)
        todo = cache.frames[:frames]
        with tempfile.TemporaryDirectory() as tmp:
            stats = render_sequence(scene, cache, f"{tmp}/f.####.exr", frames=todo, spp=spp, resolution=resolution,
                                    progress=False, log=lambda _: None)
        warm = stats.frames[1:] or stats.frames  # the first frame pays the JIT compilation
        update = float(np.median([f["update"] for f in warm]))
        render = float(np.median([f["beauty"] + f["aov"] for f in warm]))
        total = float(np.median([f["update"] + f["beauty"] + f["aov"] + f["write"] for f in warm]))
        rows.append({"scene": scene_path, "triangles": stats.triangles, "build_s": stats.build_seconds,
                     "update_s": round(update, 2), "render_s": round(render, 2),
                     "update_over_render": round(update / render, 3), "frame_s": round(total, 2),
                     "render_ns_per_sample": round(render / (resolution[0] * resolution[1] * spp) * 1e9, 1),
                     "peak_rss_mb": round(_peak_rss_mb()), "frames": stats.frames})
    for r in rows:
        r["per_sample_vs_first"] = round(r["render_ns_per_sample"] / rows[0]["render_ns_per_sample"], 2)
    if as_json:
        print(json.dumps(rows))
        return
    print(f"{resolution[0]}x{resolution[1]}, {spp} spp, median of frames 2.. (peak RSS: of this process so far)")
    print("| scene | triangles | build s | update s | render s | update/render | ns a sample | x first | s a frame | peak RSS MB |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['scene']} | {r['triangles']:,} | {r['build_s']:.1f} | {r['update_s']:.2f} | {r['render_s']:.2f} | "
              f"{r['update_over_render']:.3f} | {r['render_ns_per_sample']:.1f} | {r['per_sample_vs_first']:.2f} | "
              f"{r['frame_s']:.2f} | {r['peak_rss_mb']} |")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", default=None)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--memory-frames", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--compare", nargs="+", metavar="SCENE=CACHE")
    parser.add_argument("--resolution", default="1280x720")
    parser.add_argument("--spp", type=int, default=64)
    a = parser.parse_args()
    if a.compare:
        w, h = (int(x) for x in a.resolution.lower().split("x"))
        compare(a.compare, (w, h), a.spp, a.frames, a.json)
        return
    scene = clsway.load_scene(ROOT / "scenes" / "forest.toml")
    cache_dir = a.cache or str(ROOT / "out" / "bench_render_cache")
    need = list(range(1, max(a.frames, a.memory_frames) + 1))
    try:
        cache = clsway.open_cache(cache_dir)
        missing = [f for f in need if f not in cache.frames]
    except clsway.CacheError:
        if a.cache is None:  # our own scratch cache, from an older format or scene: start again
            import shutil
            shutil.rmtree(cache_dir, ignore_errors=True)
        missing = need
    if missing:
        clsway.simulate(scene, cache_dir, frames=need, progress=False)
    quiet = lambda _: None
    with tempfile.TemporaryDirectory() as tmp:
        big = render_sequence(scene, cache_dir, f"{tmp}/hd.####.exr", frames=need[:a.frames], spp=64,
                              resolution=(1280, 720), progress=False, log=quiet)
        small = render_sequence(scene, cache_dir, f"{tmp}/small.####.exr", frames=need[:a.memory_frames], spp=4,
                                resolution=(320, 180), progress=False, log=quiet)
    hd = big.frames[1:] or big.frames  # the first frame pays the JIT compilation
    update = float(np.median([f["update"] for f in hd]))
    render = float(np.median([f["beauty"] + f["aov"] for f in hd]))
    rss = [f["rss_mb"] for f in small.frames]
    out = {"variant": big.variant, "triangles": big.triangles, "build_seconds": big.build_seconds,
           "hd_1280x720_64spp": {"update_s": round(update, 3), "render_s": round(render, 3),
                                 "update_over_render": round(update / render, 4),
                                 "per_frame": hd},
           "memory_320x180_4spp": {"frames": len(rss), "rss_mb_first": rss[0], "rss_mb_after_5": rss[min(5, len(rss) - 1)],
                                   "rss_mb_last": rss[-1], "rss_mb_max": max(rss),
                                   "growth_after_frame_5_mb": round(rss[-1] - rss[min(5, len(rss) - 1)], 1)}}
    print(json.dumps(out, indent=None if a.json else 1))


if __name__ == "__main__":
    main()
