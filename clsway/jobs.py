"""Batch jobs as library calls: everything the CLI does, a Python user can do."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .cache import Cache, CacheError, CacheWriter, atomic_write_bytes, npz_bytes, open_cache
from .frames import Progress, parse_frames
from .scene import Scene, load_scene
from .sim import Simulation

CHECKPOINTS = "checkpoints"


def _checkpoint_path(out_dir, frame: int) -> Path:
    return Path(out_dir) / CHECKPOINTS / f"state.{frame:04d}.npz"


def _latest_checkpoint(out_dir, scene_hash: str, device: str, before: int):
    """(frame, arrays, path) of the newest readable checkpoint of this scene on this device at a frame
    before ``before``, or None."""
    folder = Path(out_dir) / CHECKPOINTS
    if not folder.is_dir():
        return None
    candidates = []
    for path in folder.glob("state.*.npz"):
        try:
            candidates.append((int(path.name.split(".")[1]), path))
        except ValueError:
            continue
    for frame, path in sorted(candidates, reverse=True):
        if frame >= before:
            continue
        try:
            with np.load(path) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                if meta.get("scene_hash") != scene_hash or meta.get("device") != device:
                    continue
                return frame, {k: z[k] for k in z.files if k != "meta"}, path
        except (OSError, ValueError, KeyError):
            continue  # a checkpoint is only ever written whole; anything unreadable is not ours
    return None


def _write_checkpoint(out_dir, sim: Simulation, scene_hash: str) -> None:
    arrays = sim.checkpoint()
    meta = {"scene_hash": scene_hash, "device": sim.rt.description, "frame": sim.frame_time}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    path = _checkpoint_path(out_dir, sim.frame_time)
    try:
        atomic_write_bytes(path, npz_bytes(arrays))
    except OSError as exc:
        raise CacheError(f"{path}: cannot write the checkpoint: {exc.strerror or exc}") from None
    for old in path.parent.glob("state.*.npz"):  # keep the newest only: they are big
        if old != path:
            old.unlink(missing_ok=True)


def simulate(scene: Scene | str | Path, out_dir, frames=None, device=None, voxels: bool = False,
             progress: bool = True, checkpoint_every: int = 24) -> Cache:
    """Simulate ``frames`` (a list or a range string; default: the scene's) into the cache
    folder ``out_dir`` and return it opened for reading.

    Resumable: frames already in the cache are not simulated again; every ``checkpoint_every``
    frames (0: never) the whole state is saved, and a rerun after a kill continues from the
    newest checkpoint before the first missing frame, giving the same bytes as an uninterrupted
    run on the same device."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    frame_list = parse_frames(frames) if isinstance(frames, (str, int)) else (list(frames) if frames else scene.frame_list)
    frame_list = sorted(set(int(f) for f in frame_list))
    scene_hash = scene.hash()
    writer = CacheWriter(out_dir, scene_hash, scene.scene.name)  # refuses another scene's folder, before any build
    done = set(writer.manifest["frames"])
    todo = [f for f in frame_list if f not in done]
    if not todo:  # e.g. `clsway run` again with new render keys: nothing to build
        return open_cache(out_dir)
    sim = Simulation(scene, device=device)
    writer.write_topology(sim.topology, {"fps": scene.time.fps, "substeps": scene.time.substeps,
                                         "trees": sim.forest.tree_count, "leaf_vertices": sim.leaf_vertex_count,
                                         "branch_vertices": sim.branch_vertex_count})
    resume = _latest_checkpoint(out_dir, scene_hash, sim.rt.description, todo[0]) if checkpoint_every else None
    if resume is not None:
        frame, arrays, path = resume
        try:
            sim.restore(arrays)
        except (ValueError, KeyError) as exc:  # e.g. left by another build of clsway with the same scene
            raise CacheError(f"{path}: checkpoint does not fit this simulation ({exc}); delete it to start over") from None
        todo = [f for f in todo if f > frame]
    else:
        sim.preroll()  # before the bar starts, so that its time-left estimate is about frames
    bar = Progress(len(todo), enabled=progress)
    since = 0
    try:
        for frame in sim.run(todo, voxels=voxels):
            writer.write_frame(frame)
            bar.update()
            since += 1
            if checkpoint_every and since >= checkpoint_every and frame.index != todo[-1]:
                _write_checkpoint(out_dir, sim, scene_hash)
                since = 0
    finally:
        bar.close()
    return open_cache(out_dir)
