"""The editor's real preview: the wind stages and a short, coarse simulation of the trees the
wind reaches, in a background thread, with progress and a cancel; per tree its lean and its
sway (the RMS of its branches' mean offset about its mean), which the page colours crowns by.

Coarse: every previewed tree at the coarsest level of detail (a voxel edge of 4 h, its leaves
carried on their twigs), the start cut to half a second, 2 s of frames: the motion is the
simulation's own, at a fraction of its cost (bench/lod.py measures what the levels keep)."""
from __future__ import annotations

import copy
import threading
import time

import numpy as np

PREVIEW_FRAMES = 48


class Cancelled(Exception):
    pass


def preview_scene(scene):
    """The scene as the preview simulates it: coarse and short (see the module's docstring)."""
    s = copy.deepcopy(scene)
    # every tree at the coarsest level: a tree stays finer only where a coarse voxel would span
    # over lod.pixels (its largest allowed value) on screen
    s.lod.enabled, s.lod.max_level, s.lod.pixels = True, 2, 1000.0
    s.time.preroll, s.time.settle, s.time.wind_in = 0.5, 0.0, 0.5
    s.contacts.enabled = False
    return s.validate()


def run_preview(scene, trees: list[int], frames: int = PREVIEW_FRAMES, progress=None, cancelled=lambda: False) -> dict:
    """Simulate ``trees`` (forest indices) of ``scene`` coarsely for ``frames`` frames; returns per
    tree its lean and sway (cm) and the seconds it took. ``progress(done, total)`` after each
    frame; raises Cancelled as soon as ``cancelled()`` says so."""
    from ..sim import Simulation
    started = time.perf_counter()
    # no leaves: the preview measures the branches, which move the same without them
    sim = Simulation(preview_scene(scene), trees=np.asarray(trees, np.int32), leaves=False)
    topo = sim.topology
    T = topo.tree_count
    tree = topo.local_tree(topo.branch_vertex_tree)  # the vertices name their trees by forest index
    rest = topo.branch_rest_positions.astype(np.float64)
    count = np.maximum(np.bincount(tree, minlength=T), 1)
    mine = {int(g): k for k, g in enumerate(topo.tree_index)}
    centroid = []
    for k, frame in enumerate(sim.run(range(1, frames + 1))):
        if cancelled():
            raise Cancelled()
        offset = frame.branch_positions - rest
        centroid.append(np.stack([np.bincount(tree, offset[:, a], T) for a in range(3)], 1) / count[:, None])
        if progress:
            progress(k + 1, frames)
    c = np.array(centroid)
    mean = c.mean(0)
    sway = np.sqrt(((c - mean) ** 2).sum(2).mean(0))
    lean = np.linalg.norm(mean, axis=1)
    return {"trees": [{"index": g, "sway_cm": round(100 * float(sway[k]), 2), "lean_cm": round(100 * float(lean[k]), 2)}
                      for g, k in sorted(mine.items())],
            "frames": frames, "seconds": round(time.perf_counter() - started, 1)}


class Preview:
    """One preview at a time, in a daemon thread; :meth:`status` is what the page polls."""

    def __init__(self):
        self._lock = threading.Lock()       # guards _state and _job
        self._starting = threading.Lock()   # one start at a time: cancel, join, launch
        self._cancel = threading.Event()
        self._state = {"state": "idle"}
        self._thread = None
        self._job = 0

    def start(self, scene, trees: list[int]) -> None:
        with self._starting:
            self._cancel.set()
            if self._thread is not None:
                self._thread.join()
            cancel = self._cancel = threading.Event()
            with self._lock:
                self._job += 1
                job = self._job
                self._state = {"state": "running", "done": 0, "total": PREVIEW_FRAMES, "trees": trees,
                               "started": time.time()}

            def work():
                try:
                    if not trees:
                        result = {"trees": [], "frames": 0, "seconds": 0.0}
                    else:
                        result = run_preview(scene, trees, progress=lambda d, t: self._set(job, done=d, total=t),
                                             cancelled=cancel.is_set)
                    self._set(job, state="done", result=result)
                except Cancelled:
                    self._set(job, state="cancelled")
                except Exception as exc:  # shown in the page; the editor keeps running
                    self._set(job, state="error", error=f"{type(exc).__name__}: {exc}")

            self._thread = threading.Thread(target=work, name="clsway-preview", daemon=True)
            self._thread.start()

    def _set(self, job: int, **values) -> None:
        with self._lock:
            if job == self._job:  # a superseded job's last words are not the page's news
                self._state = {**self._state, **values}

    def cancel(self) -> None:
        self._cancel.set()

    def status(self) -> dict:
        with self._lock:
            out = dict(self._state)
        if "started" in out:
            out["seconds"] = round(time.time() - out["started"], 1)
        return out
