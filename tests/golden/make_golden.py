"""Regenerate the golden data of tests/test_golden.py (`make golden`): a tiny scene (two small OBJ
trees, gusts and a wind path, 3 frames) simulated on PoCL, and one small EXR rendered from it.

A golden changes only in a commit that says why: it is what catches a change of behaviour that
a kernel and its NumPy reference make together.

    python tests/golden/make_golden.py [--check]    (--check: compare, write nothing)
"""
from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "oclgrind"))
FRAMES = [1, 2, 3]
EXR_FRAME = 3


def scene(obj: Path):
    import clsway
    from clsway.scene import RenderSpec, WindSpec, WindStageSpec
    return clsway.Scene(
        scene=clsway.SceneInfo(name="golden", seed=7), time=clsway.TimeSpec(substeps=4, preroll=0.1, frames="1-3"),
        trees=[clsway.TreeSpec(obj=str(obj))], forest=clsway.ForestSpec(count=2, positions=[(0, 0), (1.5, 0)]),
        lattice=clsway.LatticeSpec(voxel_size=0.2), noise=clsway.NoiseSpec(gust_amplitude=1.0, gust_size=0.5),
        wind=[WindSpec(points=[(-3, 1.5, 0), (3, 1.5, 0)], radius=0.2, coupling=0.5,
                       stages=[WindStageSpec(births=6, lifetime=1.0), WindStageSpec(births=2, split_age=0.05, lifetime=0.2)])],
        render=RenderSpec(resolution=(48, 32), spp=4, aov_spp=2),
    ).validate()


def pocl():
    from clsway.runtime import all_runtimes
    for rt in all_runtimes():
        if "portable computing language" in rt.description.lower():
            return rt
    return None


def make(folder: Path) -> tuple[dict, Path, str]:
    """Simulate and render into ``folder``; returns (frame arrays, EXR path, Mitsuba variant)."""
    import clsway
    from clsway.render import render_sequence
    from smoke import tiny_obj
    obj = folder / "tiny.obj"
    tiny_obj(obj)
    s = scene(obj)
    cache = clsway.simulate(s, folder / "cache", device=pocl(), progress=False)
    arrays = {}
    for f in FRAMES:
        frame = cache.frame(f)
        arrays[f"leaf_{f}"] = frame.leaf_positions
        arrays[f"branch_{f}"] = frame.branch_positions
        arrays[f"force_{f}"] = frame.particle_wind_force
        arrays[f"stats_{f}"] = np.frombuffer(json.dumps({k: v for k, v in frame.stats.items() if k != "seconds"},
                                                        sort_keys=True).encode(), np.uint8)
    stats = render_sequence(s, cache, str(folder / "golden.####.exr"), frames=[EXR_FRAME], progress=False,
                            log=lambda line: None)
    return arrays, folder / f"golden.{EXR_FRAME:04d}.exr", stats.variant


def main(argv) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        arrays, exr, variant = make(Path(tmp))
        if "--check" in argv:
            with np.load(HERE / "tiny_frames.npz") as z:
                worst = max(float(np.abs(z[k].astype(np.float64) - arrays[k]).max()) for k in z.files if not k.startswith("stats"))
            print(f"largest difference from the golden frames: {worst:.3g}")
            return 0
        np.savez_compressed(HERE / "tiny_frames.npz", **arrays)
        (HERE / "tiny.exr").write_bytes(exr.read_bytes())
        print(f"wrote {HERE / 'tiny_frames.npz'} and {HERE / 'tiny.exr'} (Mitsuba variant {variant})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
