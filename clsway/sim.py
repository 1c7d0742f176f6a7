"""The simulation: a Model (what never changes, uploaded once) and a State (what changes every
step), both on the OpenCL device; ``step`` reads top to bottom like SPEC §7."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import ops
from .forest import Forest, build_forest
from .lattice import Lattice, build_lattice
from .runtime import Runtime, get_runtime
from .scene import Scene
from .topology import Frame, Topology


@dataclass
class ForestLayout:
    """Where each tree's vertices and particles sit in the forest-wide arrays."""
    tree_leaf_vertex_start: np.ndarray    # (T+1,) int32
    tree_branch_vertex_start: np.ndarray  # (T+1,) int32
    tree_particle_start: np.ndarray       # (T+1,) int32
    tree_leaf_start: np.ndarray           # (T+1,) int32


def _starts(sizes) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)


class Simulation:
    """``Simulation(scene, device=None)``; ``for frame in sim.run(frames): ...``.

    The physics stages (small sway, wind) arrive with their issues; until then a step leaves
    every particle at rest and frames carry the rest pose.
    """

    def __init__(self, scene: Scene, device=None):
        t0 = time.perf_counter()
        self.scene = scene.validate()
        self.rt: Runtime = get_runtime(device)
        self.forest: Forest = build_forest(scene)
        t1 = time.perf_counter()
        self.lattices: list[Lattice] = [build_lattice(t, scene.lattice.voxel_size, scene.lattice.shell)
                                        for t in self.forest.templates]
        t2 = time.perf_counter()
        self._build_model()
        self.topology = self._build_topology()
        t3 = time.perf_counter()
        self.stats = self._build_stats()
        self.stats["build_seconds"] = {"trees": round(t1 - t0, 3), "lattices": round(t2 - t1, 3),
                                       "upload": round(t3 - t2, 3), "total": round(t3 - t0, 3)}
        self.step_count = 0

    # Model ------------------------------------------------------------------------------
    def _build_model(self) -> None:
        f, rt = self.forest, self.rt
        tpl = [f.templates[k] for k in f.tree_template]
        lat = [self.lattices[k] for k in f.tree_template]
        self.layout = ForestLayout(
            tree_leaf_vertex_start=_starts([len(t.leaf_vertex_rest) for t in tpl]),
            tree_branch_vertex_start=_starts([len(t.branch_vertex_rest) for t in tpl]),
            tree_particle_start=_starts([la.particle_count for la in lat]),
            tree_leaf_start=_starts([t.leaf_count for t in tpl]),
        )
        self.leaf_vertex_count = int(self.layout.tree_leaf_vertex_start[-1])
        self.branch_vertex_count = int(self.layout.tree_branch_vertex_start[-1])
        self.particle_count = int(self.layout.tree_particle_start[-1])
        self._d_transform = rt.to_device(f.tree_transform)
        self.leaf_vertex_tree = np.repeat(np.arange(f.tree_count, dtype=np.int32), np.diff(self.layout.tree_leaf_vertex_start))
        self.branch_vertex_tree = np.repeat(np.arange(f.tree_count, dtype=np.int32), np.diff(self.layout.tree_branch_vertex_start))
        self.particle_tree = np.repeat(np.arange(f.tree_count, dtype=np.int32), np.diff(self.layout.tree_particle_start))
        self.leaf_pos = self._place([t.leaf_vertex_rest for t in f.templates], self.leaf_vertex_tree,
                                    self.layout.tree_leaf_vertex_start, self.leaf_vertex_count)
        self.branch_pos = self._place([t.branch_vertex_rest for t in f.templates], self.branch_vertex_tree,
                                      self.layout.tree_branch_vertex_start, self.branch_vertex_count)
        self.particle_pos = self._place([la.particle_rest for la in self.lattices], self.particle_tree,
                                        self.layout.tree_particle_start, self.particle_count)

    def _place(self, per_template: list[np.ndarray], vertex_tree, tree_start, count) -> object:
        """World rest positions of one entity, expanded from its templates on the device."""
        rt, f = self.rt, self.forest
        template_start = _starts([len(a) for a in per_template])
        d_out = rt.empty(count * 12)
        ops.forest_place(rt, count, rt.to_device(vertex_tree), rt.to_device(tree_start[:-1]),
                         rt.to_device(template_start[f.tree_template]), self._d_transform,
                         rt.to_device(np.concatenate(per_template).astype(np.float32)), d_out)
        return d_out

    def _build_topology(self) -> Topology:
        f, L = self.forest, self.layout
        leaf_tris, branch_tris, leaf_of_vertex = [], [], []
        for tree, k in enumerate(f.tree_template):
            t = f.templates[k]
            leaf_tris.append(t.leaf_triangles + L.tree_leaf_vertex_start[tree])
            branch_tris.append(t.branch_triangles + L.tree_branch_vertex_start[tree])
            leaf_of_vertex.append(np.repeat(np.arange(t.leaf_count, dtype=np.int32), np.diff(t.leaf_vertex_start))
                                  + L.tree_leaf_start[tree])
        rt = self.rt
        return Topology(
            leaf_triangles=np.concatenate(leaf_tris).astype(np.int32),
            branch_triangles=np.concatenate(branch_tris).astype(np.int32),
            leaf_rest_positions=rt.to_host(self.leaf_pos, (self.leaf_vertex_count, 3), np.float32),
            branch_rest_positions=rt.to_host(self.branch_pos, (self.branch_vertex_count, 3), np.float32),
            leaf_vertex_tree=self.leaf_vertex_tree, branch_vertex_tree=self.branch_vertex_tree,
            leaf_vertex_leaf=np.concatenate(leaf_of_vertex).astype(np.int32),
            tree_template=f.tree_template, tree_transform=f.tree_transform,
        )

    def _build_stats(self) -> dict:
        f = self.forest
        return {
            "device": self.rt.description,
            "trees": f.tree_count,
            "templates": [dict(name=t.name, **t.counts(), lattice=la.stats()) for t, la in zip(f.templates, self.lattices)],
            "leaf_vertices": self.leaf_vertex_count,
            "branch_vertices": self.branch_vertex_count,
            "voxel_particles": self.particle_count,
            "leaf_triangles": int(len(self.topology.leaf_triangles)),
            "branch_triangles": int(len(self.topology.branch_triangles)),
        }

    # Stepping ---------------------------------------------------------------------------
    def step(self) -> None:
        """One simulation step (SPEC §7). At rest until the physics stages land."""
        self.step_count += 1

    def run(self, frames, voxels: bool = False):
        """Yield a :class:`Frame` for each frame number in ``frames`` (ascending), stepping
        ``substeps`` per frame from the previous one."""
        frames = sorted(int(x) for x in frames)
        current = frames[0] - 1 if frames else 0
        for index in frames:
            started = time.perf_counter()
            for _ in range((index - current) * self.scene.time.substeps):
                self.step()
            current = index
            yield self._frame(index, voxels, time.perf_counter() - started)

    def _frame(self, index: int, voxels: bool, seconds: float) -> Frame:
        rt = self.rt
        leaf = rt.to_host(self.leaf_pos, (self.leaf_vertex_count, 3), np.float32)
        branch = rt.to_host(self.branch_pos, (self.branch_vertex_count, 3), np.float32)
        stats = {"step": self.step_count, "seconds": round(seconds, 4),
                 "nan_count": int(np.count_nonzero(~np.isfinite(leaf)) + np.count_nonzero(~np.isfinite(branch)))}
        vox = rt.to_host(self.particle_pos, (self.particle_count, 3), np.float32) if voxels else None
        return Frame(index, leaf, branch, stats, vox)
