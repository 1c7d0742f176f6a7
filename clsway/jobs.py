"""Batch jobs as library calls: everything the CLI does, a Python user can do."""
from __future__ import annotations

from pathlib import Path

from .cache import Cache, CacheWriter, open_cache
from .frames import Progress, parse_frames
from .scene import Scene, load_scene
from .sim import Simulation


def simulate(scene: Scene | str | Path, out_dir, frames=None, device=None, voxels: bool = False,
             progress: bool = True) -> Cache:
    """Simulate ``frames`` (a list or a range string; default: the scene's) into the cache
    folder ``out_dir`` and return it opened for reading."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    frame_list = parse_frames(frames) if isinstance(frames, (str, int)) else (list(frames) if frames else scene.frame_list)
    sim = Simulation(scene, device=device)
    writer = CacheWriter(out_dir, scene.hash(), scene.scene.name,
                         {"fps": scene.time.fps, "substeps": scene.time.substeps, "trees": sim.forest.tree_count,
                          "leaf_vertices": sim.leaf_vertex_count, "branch_vertices": sim.branch_vertex_count})
    writer.write_topology(sim.topology)
    sim.preroll()  # before the bar starts, so that its time-left estimate is about frames
    bar = Progress(len(frame_list), enabled=progress)
    try:
        for frame in sim.run(frame_list, voxels=voxels):
            writer.write_frame(frame)
            bar.update()
    finally:
        bar.close()
    return open_cache(out_dir)
