"""Batch jobs as library calls: everything the CLI does, a Python user can do."""
from __future__ import annotations

import json
import queue
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

from .atomic import atomic_output
from .cache import Cache, CacheWriter, open_cache, tile_dir
from .errors import CacheError, SceneError
from .frames import Progress, as_frame_list
from .kernel_source import changed_sources, digests
from .scene import Scene, load_scene
from .sim import CHECKPOINT_VERSION, Simulation
from .tiles import WHOLE, TileSpec

CHECKPOINTS = "checkpoints"


def _checkpoint_path(out_dir, frame: int, tile: TileSpec = WHOLE) -> Path:
    return tile_dir(out_dir, tile) / CHECKPOINTS / f"state.{frame:04d}.npz"


def _latest_checkpoint(out_dir, scene_hash: str, device: str, before: int, tile: TileSpec = WHOLE):
    """(frame, path) of the newest readable checkpoint of this scene and tile on this device, of
    this checkpoint version, at a frame before ``before``, or None (older versions are not ours to
    read: the run starts over and gives the same frames)."""
    folder = tile_dir(out_dir, tile) / CHECKPOINTS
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
                if (meta.get("scene_hash") != scene_hash or meta.get("device") != device
                        or meta.get("version") != CHECKPOINT_VERSION or meta.get("tile", str(WHOLE)) != str(tile)):
                    continue
                return frame, path
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            continue  # a checkpoint is only ever written whole; anything unreadable is not ours
    return None


def _write_checkpoint(out_dir, sim: Simulation, scene_hash: str) -> None:
    """The whole state, streamed field by field into an .npz (uncompressed: the state is mostly
    random floats), at most 64 MB of it in memory at a time; written whole or not at all."""
    meta = {"scene_hash": scene_hash, "device": sim.backend.description, "frame": sim.frame_time,
            "version": CHECKPOINT_VERSION, "tile": str(sim.tile)}
    meta_bytes = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    path = _checkpoint_path(out_dir, sim.frame_time, sim.tile)
    entries = [*sim.checkpoint_stream(), ("meta", meta_bytes.shape, meta_bytes.dtype, iter([meta_bytes]))]
    try:
        with atomic_output(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
            for key, shape, dtype, pieces in entries:
                with archive.open(f"{key}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_2_0(f, {"descr": np.lib.format.dtype_to_descr(dtype),
                                                             "fortran_order": False, "shape": tuple(shape)})
                    for piece in pieces:
                        f.write(np.ascontiguousarray(piece).data)
    except OSError as exc:
        raise CacheError(f"{path}: cannot write the checkpoint: {exc.strerror or exc}") from None
    for old in path.parent.glob("state.*.npz"):  # keep the newest only: they are big
        if old != path:
            old.unlink(missing_ok=True)


# A checkpoint is written at most once per this many times its own write time: at most 5% of a run.
CHECKPOINT_COST_RATIO = 19.0


def checkpoint_due(frames_since: int, seconds_since: float, last_write_seconds: float,
                   every: int, minutes: float) -> bool:
    """Whether to save the state now: ``every`` frames since the last (0: not by count), or
    ``minutes`` of wall time since the last (or the start; 0: not by time) and at least
    CHECKPOINT_COST_RATIO times as long as the last one took to write, so that writing them costs
    at most 1 / (1 + CHECKPOINT_COST_RATIO) = 5% of the run however large the state."""
    if every and frames_since >= every:
        return True
    return bool(minutes) and seconds_since >= max(60.0 * minutes, CHECKPOINT_COST_RATIO * last_write_seconds)


class FrameWriter:
    """Writes a CacheWriter's frames on a thread of its own, one behind the simulation: the device
    steps the next frame while the last one is encoded and written (at the paper's 200 trees
    0.6 s a frame, a tenth of it). At most one frame waits, so memory holds two frames at most;
    frames are written in the order given. A write's error is raised by the next :meth:`put` or
    by :meth:`drain`, which waits for every frame given to be written (call it before a
    checkpoint, and before leaving the run whatever happened, so that no simulated frame is
    lost)."""

    def __init__(self, writer: CacheWriter):
        self.writer = writer
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._failed = False  # after a failed write nothing more is written (the cache ends at the last good frame)
        self._thread = threading.Thread(target=self._work, name="clsway-frame-writer", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            frame = self._queue.get()
            try:
                if frame is not None and not self._failed:
                    self.writer.write_frame(frame)
            except BaseException as exc:  # handed to the simulating thread
                self._error, self._failed = exc, True
            finally:
                self._queue.task_done()
            if frame is None:
                return

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def put(self, frame) -> None:
        self._raise()
        self._queue.put(frame)

    def drain(self) -> None:
        self._queue.join()
        self._raise()

    def close(self) -> None:
        """Write what is queued, end the thread, raise a pending error."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._raise()


def simulate(scene: Scene | str | Path, out_dir, frames=None, device=None, voxels: bool = False,
             progress: bool = True, checkpoint_every: int = 0, checkpoint_minutes: float = 10.0,
             tile: TileSpec | str | None = None) -> Cache:
    """Simulate ``frames`` (a list or a range string; default: the scene's) into the cache
    folder ``out_dir`` and return it opened for reading.

    ``tile`` (``"K/N"`` or a TileSpec): simulate that tile of the forest only (clsway.tiles),
    into the cache's tile K of N; run every tile, anywhere, and the cache holds the whole
    forest's frames, bit for bit as from one run.

    Resumable: frames already in the cache are not simulated again; the whole state is saved
    every ``checkpoint_minutes`` of wall time (never more than 5% of it: see
    :func:`checkpoint_due`) and, when ``checkpoint_every`` is set, every that many frames (both 0:
    never); a rerun after a kill continues from the newest checkpoint before the first missing
    frame, giving the same bytes as an uninterrupted run on the same device. A tile whose frames
    were written on another device is simulated again whole (devices round differently, and a
    tile's frames must come from one)."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    tile = TileSpec.parse(tile) if isinstance(tile, str) else (tile or WHOLE)
    if tile.count > scene.forest.count:
        raise SceneError.at(str(scene.source or '<python scene>'), ("forest", "count"), f"{tile.count} tiles for {scene.forest.count} "
                         "trees: at most one tile per tree")
    frame_list = sorted(set(int(f) for f in as_frame_list(frames, scene.frame_list)))
    scene_hash = scene.hash()
    # refuses another scene's folder, before any build
    writer = CacheWriter(out_dir, scene_hash, scene.scene.name, tile=tile,
                         info={"fps": scene.time.fps, "substeps": scene.time.substeps, "trees": scene.forest.count})
    done = set(writer.manifest["frames"])
    todo = [f for f in frame_list if f not in done]
    if not todo:  # e.g. `clsway run` again with new render keys: nothing to build
        return open_cache(out_dir)
    changed = changed_sources(writer.manifest["kernels"]) if done and "kernels" in writer.manifest else []
    if changed:  # its frames would not be one simulation's
        raise CacheError(f"{writer.manifest_path}: the frames in this cache were simulated by other kernels: "
                         f"{', '.join(changed)} changed since; simulate into a new folder (or delete this one)")
    sim = Simulation(scene, device=device, tile=tile)
    device_name = sim.backend.description
    if writer.manifest.get("device", device_name) != device_name and writer.manifest["frames"]:
        # redone whole, topology too (the rest poses are placed on the device): no tile mixes devices
        writer.manifest.update(frames=[], device=device_name, topology_written=False, kernels=digests())
        todo = sorted(set(frame_list) | done)
    b = sim.build
    writer.write_topology(sim.topology, {"device": device_name, "kernels": digests(), "halo_trees": int((~b.tree_output).sum()),
                                         "tree_particles": np.diff(b.particles.tree_start)[b.tree_output].tolist(),
                                         "leaf_vertices": int(len(sim.topology.leaf_rest_positions)),
                                         "branch_vertices": int(len(sim.topology.branch_rest_positions))})
    checkpoints = bool(checkpoint_every or checkpoint_minutes)
    resume = _latest_checkpoint(out_dir, scene_hash, device_name, todo[0], tile) if checkpoints else None
    if resume is not None:
        frame, path = resume
        try:
            with np.load(path) as arrays:
                sim.restore(arrays)
        except (ValueError, KeyError) as exc:  # e.g. left by another build of clsway with the same scene
            raise CacheError(f"{path}: checkpoint does not fit this simulation ({exc}); delete it to start over") from None
        todo = [f for f in todo if f > frame]
        writer.manifest.setdefault("resumed_from", []).append(frame)  # for a farm's log: where each rerun began
    else:
        start_bar = Progress(sim.startup_steps, label="start-up", enabled=progress, unit="step", prefix="Start-up")
        try:  # before the frames' bar, so that its time-left estimate is about frames
            sim.preroll(on_step=start_bar.update)
        finally:
            start_bar.close()
    since, since_time, write_seconds = 0, time.monotonic(), 0.0

    frames_out = FrameWriter(writer)

    def save() -> None:
        nonlocal since, since_time, write_seconds
        started = time.monotonic()
        frames_out.drain()  # a checkpoint never runs ahead of the frames written
        _write_checkpoint(out_dir, sim, scene_hash)
        since, since_time = 0, time.monotonic()
        write_seconds = since_time - started

    # The lead-in to the first frame asked for (frame 150's is 600 steps, 30 minutes at the
    # paper's scale) is checkpointed by time, as the frames are.
    while sim.frame_time < todo[0] - 1:
        sim.advance(sim.frame_time + 1)
        if checkpoint_due(0, time.monotonic() - since_time, write_seconds, 0, checkpoint_minutes):
            save()
    bar = Progress(len(todo), enabled=progress)
    try:
        for frame in sim.run(todo, voxels=voxels):
            frames_out.put(frame)
            bar.update()
            since += 1
            if frame.index != todo[-1] and checkpoint_due(since, time.monotonic() - since_time, write_seconds,
                                                          checkpoint_every, checkpoint_minutes):
                save()
    finally:
        try:  # every frame simulated is written, a failure or not
            frames_out.close()
        finally:
            bar.close()
    return open_cache(out_dir)


def info(scene: Scene | str | Path, device=None, tile: TileSpec | str | None = None) -> dict:
    """Build the scene (no simulation; ``tile``: that tile of it) and return its statistics:
    what ``clsway info`` prints."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    return Simulation(scene, device=device, tile=tile).stats


def info_text(stats: dict) -> str:
    """The statistics of :func:`info` as the lines ``clsway info`` prints."""
    lines = [f"{stats['trees']} trees on {stats['device']} ({stats['fidelity']} fidelity), "
             f"step {stats['dt'] * 1000:.2f} ms, {stats['leaf_substeps']} leaf substeps"]
    if "tile" in stats:
        lines.append(f"  tile {stats['tile']}: own trees {stats['tile_trees']}, halo trees {stats['halo_trees']} "
                     "(simulated for the contacts, not shown)")
    for t in stats["templates"]:
        la = t["lattice"]
        lines.append(f"  {t['name']}: {t['branch_polygons']:,} branch / {t['leaf_polygons']:,} leaf polygons, "
                     f"{t['leaves']:,} leaves, {t['bones']:,} bones; lattice h {la['h']:.3f} m, "
                     f"{' x '.join(map(str, la['dims']))} voxels, {la['particles']:,} particles")
    lines.append(f"  forest: {stats['voxel_particles']:,} voxel particles, {stats['leaf_vertices']:,} leaf and "
                 f"{stats['branch_vertices']:,} branch vertices; built in {stats['build_seconds']['total']} s")
    mem = stats["device_memory_estimate"]
    lines.append(f"  device memory: about {mem['total'] / 2**30:.2f} GiB of {mem['device'] / 2**30:.1f} GiB ("
                 + ", ".join(f"{k} {v / 2**30:.2f}" for k, v in mem.items() if k not in ("total", "device")) + ")")
    for w in stats.get("winds", []):
        if "curve" in w:
            lines.append(f"  wind {w['index']}: from {w['curve']} ({w['curve_prim']}, {w['curve_kind']}): "
                         f"{w['curve_points']} control points, at most {w['curve_deviation_cm']} cm from the drawn curve")
        size = " x ".join(f"{x:.0f}" for x in w["space_size"])
        lines.append(f"  wind {w['index']}: path {w['length']:.1f} m, pool {w['slots']:,} particles "
                     f"(steady state needs {w['needed']:,}), collision space {size} m in {w['cells']:,} cells of "
                     f"{w['cell_edge']:.2f} m, {w['trees_inside']} trees inside")
    return "\n".join(lines)
