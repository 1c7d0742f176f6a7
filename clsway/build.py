"""From a scene to what the simulation allocates: the forest and its lattices, the wind plan, the
dims table, and the Model's arrays on the host (everything but the world rest poses, which the
forest stage computes on the backend). Nothing here touches a device."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import lod
from .camera import framing_sample
from .errors import SceneError
from .forest import Forest, build_forest
from .lattice import Lattice, LatticeError, block_table, build_lattice, gust_grid
from .constants import LATTICE_LANES
from .scene import Scene
from .stages import contacts as contact_stage
from .stages.branches import root_anchor
from .stages import watchdog
from .stages import wind as wind_stage
from .stages.leaves import flutter_table, leaf_across, leaf_normals, leaf_substeps, leaves_uniform, vertex_springs
from .stages.noise import NoiseFilter, design, state_factor
from .tiles import WHOLE, TileSpec, halo, partition
from .topology import Topology
from .indexing import start_offsets


@dataclass
class Entity:
    """Where one kind of element sits: per tree in the forest arrays, per template in the shared ones."""
    tree_start: np.ndarray           # (T+1,) int32 first element of each tree in the forest arrays
    tree_template_start: np.ndarray  # (T,) int32 first element of the tree's template in template arrays
    element_tree: np.ndarray         # (N,) int32 tree of each element

    @property
    def count(self) -> int:
        return int(self.tree_start[-1])


def _entity(tree_variant: np.ndarray, variant_sizes: list[int], keep: np.ndarray | None = None) -> Entity:
    """``keep``: per tree, False for a tree without elements of this kind (its template's are skipped)."""
    template_start = start_offsets(variant_sizes)
    sizes = [variant_sizes[k] if keep is None or keep[i] else 0 for i, k in enumerate(tree_variant)]
    return Entity(start_offsets(sizes), template_start[tree_variant].astype(np.int32),
                  np.repeat(np.arange(len(tree_variant), dtype=np.int32), sizes))


def _concat_csr(starts: list[np.ndarray]) -> np.ndarray:
    """Join per-template CSR start arrays into one over the concatenated element arrays."""
    base = start_offsets([a[-1] for a in starts])
    return np.concatenate([a[:-1] + base[k] for k, a in enumerate(starts)] + [base[-1:]]).astype(np.int32)


def _cat(arrays, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate(arrays), dtype=dtype)


class Build:
    """Everything the simulation needs before it allocates: ``Build(scene)``.

    The shared (``template_*``) arrays are laid out per *variant*: a tree template with the
    lattice of one level of detail (clsway.lod). Variant k < len(templates) is template k at full
    resolution, so that without level of detail variants and templates are the same; the coarser
    variants the forest uses follow. What the frames show (topology, species) stays per template."""

    def __init__(self, scene: Scene, tile: TileSpec | None = None, trees=None, lattice_lanes: int = LATTICE_LANES,
                 leaves: bool = True):
        """``tile``: build only that tile's trees (plus, with contacts on, their halo; see
        clsway.tiles), with every forest-wide choice made as for the whole forest: the wind plan,
        the levels of detail, the variants and the leaf substeps, and the trees' noise keyed by
        their index in the whole forest. ``trees``: instead of a tile, these trees (whole-forest
        indices), each as it moves in the whole forest (the editor's preview). ``leaves=False``: no
        tree carries leaves (nothing else reads them: the bones and the lattice move the same), for
        a run that measures the branches only (the editor's preview)."""
        self.scene = scene
        self.tile = tile or WHOLE
        if trees is not None and self.tile.count > 1:
            raise ValueError("a build takes a tile or a list of trees, not both")
        self.origin = str(scene.source) if scene.source else "<python scene>"
        self.paper = scene.scene.fidelity == "paper"
        t0 = time.perf_counter()
        whole: Forest = build_forest(scene)
        self.forest_whole = whole
        t1 = time.perf_counter()
        spec = scene.lattice
        try:
            fine = [build_lattice(t, spec.voxel_size, spec.shell, spec.fill) for t in whole.templates]
        except LatticeError as exc:
            raise SceneError.at(self.origin, ("lattice", "voxel_size"), str(exc)) from None
        # the wind plan, contacts and wind hits see every tree at full resolution, whatever its level
        whole_h_full = np.array([fine[k].h for k in whole.tree_template], np.float32) * whole.tree_scale.astype(np.float32)
        whole_box = self._tree_boxes(whole, fine)
        whole_level = lod.tree_levels(scene, *whole_box, whole_h_full, self._framing_points)
        self.variant_template, self.variant_level, whole_variant = self._variants(whole, whole_level)
        try:
            self.lattices: list[Lattice] = fine + [
                build_lattice(whole.templates[k], fine[k].h * 2 ** level, spec.shell, -(-spec.fill // 2 ** level), level=level)
                for k, level in zip(self.variant_template[len(fine):], self.variant_level[len(fine):])]
        except LatticeError as exc:
            raise SceneError.at(self.origin, ("lod", "max_level"), str(exc)) from None
        self.seconds = {"trees": round(t1 - t0, 3), "lattices": round(time.perf_counter() - t1, 3)}
        self.contacts_on = scene.contacts.enabled and not self.paper  # contacts are ours: off in paper mode
        subset = trees is not None or self.tile.count > 1
        if trees is not None:
            own = np.unique(np.asarray(trees, np.int32))
            if len(own) == 0 or own[0] < 0 or own[-1] >= whole.tree_count:
                raise SceneError(f"{self.origin}: trees {own.tolist()[:5]}...: the forest has trees 0-{whole.tree_count - 1}")
        else:
            try:
                own = partition(whole.tree_position[:, [0, 2]], self.tile.count)[self.tile.index - 1]
            except ValueError as exc:
                raise SceneError.at(self.origin, ("forest", "count"), f"tile {self.tile}: {exc}") from None
        ring = halo(*whole_box, own) if self.contacts_on and subset else np.zeros(0, np.int32)
        self.tree_global = np.union1d(own, ring).astype(np.int32)  # the trees simulated, in the whole forest's order
        self.tree_output = np.isin(self.tree_global, own)          # which of them the frames show
        self._output_rows: dict[str, np.ndarray] = {}
        sel = self.tree_global
        self.forest = f = Forest(whole.templates, whole.tree_template[sel], whole.tree_position[sel],
                                 whole.tree_scale[sel], whole.tree_transform[sel])
        self.tree_scale = f.tree_scale.astype(np.float32)
        self.tree_h_full = whole_h_full[sel]
        self.tree_box = (whole_box[0][sel], whole_box[1][sel])
        self.tree_level = whole_level[sel]
        self.tree_variant = whole_variant[sel]
        tpl, lat, tv = self.templates, self.lattices, self.tree_variant
        sizes = {"particle": [la.particle_count for la in lat], "bone": [t.bone_count for t in tpl],
                 "branch_vertex": [len(t.branch_vertex_rest) for t in tpl], "leaf": [t.leaf_count for t in tpl],
                 "leaf_vertex": [len(t.leaf_vertex_rest) for t in tpl]}
        # where each tree's elements start in the whole forest's arrays: the frames' global numbering
        self.whole_tree_start = {k: start_offsets([v[i] for i in whole_variant]) for k, v in sizes.items()}
        self.particles = _entity(tv, sizes["particle"])
        self.lattice_lanes = lattice_lanes  # the lattice blocks cut for the backend that will step them
        self.template_lattice_blocks = [-(-la.particle_count // lattice_lanes) for la in lat]
        self.lattice_blocks = _entity(tv, self.template_lattice_blocks)
        self.bones = _entity(tv, sizes["bone"])
        self.branch_vertices = _entity(tv, sizes["branch_vertex"])
        # A halo tree has no leaves: contacts move leaves out of capsules and never push anything
        # with them, so no halo leaf can reach the tile's frames (about a fifth of a tree's steps).
        with_leaves = self.tree_output & leaves
        self.leaves = _entity(tv, sizes["leaf"], with_leaves)
        self.leaf_vertices = _entity(tv, sizes["leaf_vertex"], with_leaves)
        self.gust_on = scene.noise.gust_amplitude > 0 and not self.paper  # gusts are ours: off in paper mode
        # every level interpolates the same gust grid: the full-resolution lattice's
        self.gust_grids = ([gust_grid(la, scene.noise.gust_size, fine[k]) for la, k in zip(lat, self.variant_template)]
                           if self.gust_on else None)
        self.gust_nodes = _entity(tv, [g[2] for g in self.gust_grids] if self.gust_on else [0] * len(tpl))
        self.tree_h = np.array([lat[v].h for v in tv], np.float32) * self.tree_scale
        self.noise_filter: NoiseFilter = design(scene.noise.beta, scene.dt * scene.noise_stride, scene.noise.f_min,
                                                scene.noise_f_max)
        springs = [vertex_springs(t) for t in f.templates]
        self.springs = [springs[k] for k in self.variant_template]
        uniform = [leaves_uniform(t, sp) for t, sp in zip(f.templates, springs)]
        self.tree_leaf_lanes = np.array([uniform[self.variant_template[v]] for v in self.tree_variant], np.uint8)
        self.leaf_substeps = max(leaf_substeps(t, scene.leaves, scene.dt) for t in f.templates)
        # flutter only where a wind can hit leaves, and not in the paper's model
        self.flutter_table = (flutter_table(scene.dt, tuple(scene.leaves.flutter_band), scene.scene.seed)
                              if scene.wind and scene.leaves.flutter > 0 and not self.paper else np.zeros(0, np.float32))
        bone_radius = [contact_stage.bone_radius(t) for t in f.templates]
        self.bone_radius = [bone_radius[k] for k in self.variant_template]
        # the capsules' grid may cover the simulated trees only: no contact depends on its extent
        self.contact_grid = self._contact_grid() if self.contacts_on else None
        self.wind_plan = None
        if scene.wind:
            self.wind_plan = wind_stage.plan_winds(scene.wind, scene.dt, scene.time.substeps,
                                                   round(scene.time.preroll / scene.dt), *whole_box, whole_h_full,
                                                   self.origin, paper=self.paper, seed=scene.scene.seed,
                                                   clip=self.tree_box if subset else None)

    def output_rows(self, entity: str) -> np.ndarray | None:
        """Rows of ``entity`` ('particle', 'leaf_vertex', 'branch_vertex', ...) in the simulated
        arrays that belong to the tile's own trees (what its frames show); None where that is
        every row (no halo)."""
        if self.tree_output.all():
            return None
        if entity in self._output_rows:
            return self._output_rows[entity]
        e = getattr(self, {"particle": "particles", "leaf_vertex": "leaf_vertices", "branch_vertex": "branch_vertices",
                           "leaf": "leaves", "bone": "bones"}[entity])
        self._output_rows[entity] = rows = np.flatnonzero(self.tree_output[e.element_tree])
        return rows

    @property
    def templates(self) -> list:
        """The tree template of every variant."""
        return [self.forest.templates[k] for k in self.variant_template]

    @staticmethod
    def _variants(f: Forest, tree_level: np.ndarray) -> tuple[list[int], list[int], np.ndarray]:
        """Template and level of every variant, and each tree's variant: the full-resolution
        variants first (one per template, used or not), then each coarser (template, level) that
        a tree has, in that order."""
        count = len(f.templates)
        coarse = sorted({(int(k), int(level)) for k, level in zip(f.tree_template, tree_level) if level > 0})
        template = list(range(count)) + [k for k, _ in coarse]
        level = [0] * count + [lv for _, lv in coarse]
        index = {(k, lv): count + i for i, (k, lv) in enumerate(coarse)}
        tree_variant = np.array([index.get((int(k), int(lv)), int(k)) for k, lv in zip(f.tree_template, tree_level)],
                                np.int32)
        return template, level, tree_variant

    def _framing_points(self) -> np.ndarray:
        """The points the automatic camera frames (clsway.camera.framing_points), computed here on
        the host from the templates' rest poses: for level of detail without camera keys."""
        f = self.forest_whole
        parts = []
        for key in ("leaf_vertex_rest", "branch_vertex_rest"):
            for tree, k in enumerate(f.tree_template):
                m = f.tree_transform[tree].reshape(3, 4).astype(np.float64)
                parts.append(getattr(f.templates[k], key).astype(np.float64) @ m[:, :3].T + m[:, 3])
        return framing_sample(np.concatenate(parts).astype(np.float32))

    @staticmethod
    def _tree_boxes(forest: Forest, lattices: list[Lattice]) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box (T,3) lo, hi of every tree's lattice (``lattices``: per template)."""
        lo, hi = [], []
        for tree, k in enumerate(forest.tree_template):
            la = lattices[k]
            corners = la.origin + la.h * np.array(np.meshgrid(*[[0, n] for n in la.dims], indexing="ij")).reshape(3, -1).T
            m = forest.tree_transform[tree].reshape(3, 4).astype(np.float64)
            world = corners @ m[:, :3].T + m[:, 3]
            lo.append(world.min(0))
            hi.append(world.max(0))
        return np.array(lo), np.array(hi)

    def _contact_grid(self) -> "contact_stage.ContactGrid":
        tpl, tree_template = self.forest.templates, self.forest.tree_template
        length = np.concatenate([np.linalg.norm(tpl[k].bone_tail - tpl[k].bone_head, axis=1) * self.tree_scale[i]
                                 for i, k in enumerate(tree_template)])
        radius = np.concatenate([self.bone_radius[k] * self.tree_scale[i] for i, k in enumerate(tree_template)])
        return contact_stage.plan_grid(*self.tree_box, length, radius, self.scene.contacts.cell_size)

    def dims(self) -> dict[str, int]:
        tpl, lat = self.templates, self.lattices
        rank = state_factor(self.noise_filter).shape[1]
        template_particles = sum(la.particle_count for la in lat)
        out = {
            "trees": self.forest.tree_count,
            "particles": self.particles.count, "template_particles": template_particles,
            "lattice_blocks": self.lattice_blocks.count,
            "template_lattice_blocks": sum(self.template_lattice_blocks),
            "bones": self.bones.count, "template_bones": sum(t.bone_count for t in tpl),
            "branch_vertices": self.branch_vertices.count,
            "template_branch_vertices": sum(len(t.branch_vertex_rest) for t in tpl),
            "leaves": self.leaves.count, "template_leaves": sum(t.leaf_count for t in tpl),
            "leaf_vertices": self.leaf_vertices.count, "template_leaf_vertices": sum(len(t.leaf_vertex_rest) for t in tpl),
            "template_springs": sum(len(s[1]) for s in self.springs),
            "gust_nodes": self.gust_nodes.count, "gust_template_particles": template_particles if self.gust_on else 0,
            "noise_sections": self.noise_filter.sections, "noise_taps": self.noise_filter.sections + 1, "noise_rank": rank,
            "paths": 0, "path_samples": 0, "segments": 0, "wind_slots": 0, "cells": 0, "cell_rows": 0, "scan_blocks": 0,
        }
        if self.wind_plan is not None:
            out.update(self.wind_plan.dims())
        g = self.contact_grid
        out.update(contact_bones=out["bones"] if g else 0, contact_leaf_vertices=out["leaf_vertices"] if g else 0,
                   contact_branch_vertices=out["branch_vertices"] if g else 0, contact_cells=g.cell_count if g else 0,
                   contact_entries=g.capacity if g else 0, contact_scan_blocks=g.scan_blocks if g else 0)
        out["watch_blocks"] = watchdog.blocks(max(out["particles"], out["bones"], out["branch_vertices"], out["leaf_vertices"]))
        out["flutter_samples"] = len(self.flutter_table)
        return out

    def derived_params(self) -> dict:
        """What Params takes from the build rather than the scene."""
        f = self.noise_filter
        out = dict(noise_sections=f.sections, noise_rank=state_factor(f).shape[1], noise_gain=f.gain,
                   leaf_substeps=self.leaf_substeps, flutter_samples=len(self.flutter_table))
        if self.wind_plan is not None:
            p = self.wind_plan
            out.update(cell_total=p.cell_count, scan_block_size=p.scan_block_size, path_count=len(p.paths))
        if self.contact_grid is not None:
            g = self.contact_grid
            out.update(contacts=1, contact_inv_edge=1.0 / g.edge, contact_cell_total=g.cell_count,
                       contact_scan_block_size=g.scan_block_size, contact_entry_capacity=g.capacity)
        return out

    def model_arrays(self) -> dict[str, np.ndarray]:
        """The Model's fields on the host, but the world rest poses (see :meth:`template_positions`)."""
        f, tpl, lat = self.forest, self.templates, self.lattices
        d: dict[str, np.ndarray] = {"tree_key": self.tree_global.astype(np.uint32), "tree_transform": f.tree_transform, "tree_scale": self.tree_scale, "tree_h": self.tree_h,
                                    "tree_particle_radius": 0.5 * self.tree_h_full,
                                    "tree_leaves_carried": (self.tree_level > 0).astype(np.uint8),
                                    "tree_leaf_lanes": self.tree_leaf_lanes,
                                    "tree_link_scale": lod.link_scale(self.tree_level),
                                    "tree_noise_scale": lod.noise_scale(self.tree_level)}
        for entity, e in (("particle", self.particles), ("bone", self.bones), ("branch_vertex", self.branch_vertices),
                          ("leaf", self.leaves), ("leaf_vertex", self.leaf_vertices)):
            d[f"{entity}_tree"], d[f"tree_{entity}_start"] = e.element_tree, e.tree_start
            d[f"tree_template_{entity}_start"] = e.tree_template_start
        d["template_particle_neighbors"] = _cat([la.particle_neighbors for la in lat], np.int32)
        blocks = [block_table(la.particle_neighbors, self.lattice_lanes) for la in lat]
        d["template_lattice_block_first"] = _cat([b[0] for b in blocks], np.int32)
        d["template_lattice_block_present"] = _cat([b[1] for b in blocks], np.uint16)  # a bit a lane, up to 16
        d["lattice_block_tree"] = self.lattice_blocks.element_tree
        d["tree_lattice_block_start"] = self.lattice_blocks.tree_start
        d["tree_template_lattice_block_start"] = self.lattice_blocks.tree_template_start
        d["template_particle_pinned"] = _cat([la.particle_pinned for la in lat], np.uint8)
        d["particle_key"] = _cat([lat[v].particle_key for v in self.tree_variant], np.uint32)
        nf = self.noise_filter
        d["noise_zero"], d["noise_pole"], d["noise_state_factor"] = nf.zero, nf.pole, state_factor(nf)
        g = self.gust_nodes
        d["gust_node_tree"] = g.element_tree
        d["gust_node_key"] = (np.arange(g.count, dtype=np.int64) - g.tree_start[g.element_tree]).astype(np.uint32)
        d["tree_gust_node_start"] = g.tree_start
        if self.gust_on:
            d["template_particle_gust_node"] = _cat([grid[0] for grid in self.gust_grids], np.int32)
            d["template_particle_gust_weight"] = _cat([grid[1] for grid in self.gust_grids], np.float32)
        d["template_bone_parent"] = _cat([t.bone_parent for t in tpl], np.int32)
        d["template_bone_tip_particle"] = _cat([la.bone_tip_particle for la in lat], np.int32)
        d["template_bone_tip_R"] = _cat([la.bone_tip_R for la in lat], np.float32)
        d["template_bone_radius"] = _cat(self.bone_radius, np.float32)
        if self.contact_grid is not None:
            d["contact_grid_lo"], d["contact_grid_dims"] = self.contact_grid.lo, self.contact_grid.dims
        d["template_branch_vertex_bones"] = _cat([t.branch_vertex_bones for t in tpl], np.int32)
        d["template_branch_vertex_weights"] = _cat([t.branch_vertex_weights for t in tpl], np.float32)
        d["template_branch_vertex_anchor"] = _cat([root_anchor(t.branch_vertex_rest[:, 1], 0.0 if self.paper else
                                                               self.scene.bones.root_height) for t in tpl], np.float32)
        d["template_leaf_vertex_start"] = _concat_csr([t.leaf_vertex_start for t in tpl])
        d["template_leaf_bone"] = _cat([t.leaf_bone for t in tpl], np.int32)
        d["template_leaf_vertex_particle"] = _cat([la.leaf_vertex_particle for la in lat], np.int32)
        d["template_leaf_vertex_R"] = _cat([la.leaf_vertex_R for la in lat], np.float32)
        d["template_leaf_vertex_leaf"] = _cat([t.leaf_vertex_leaf for t in tpl], np.int32)
        d["template_leaf_vertex_petiole"] = _cat([t.leaf_vertex_petiole for t in tpl], np.uint8)
        d["template_leaf_vertex_across"] = _cat([leaf_across(t) for t in tpl], np.float32)
        d["template_leaf_normal"] = _cat([leaf_normals(t) for t in tpl], np.float32)
        d["flutter_table"] = self.flutter_table
        d["template_spring_start"] = _concat_csr([s[0] for s in self.springs])
        d["template_spring_other"] = _cat([s[1] for s in self.springs], np.int32)
        d["template_spring_weight"] = _cat([s[2] for s in self.springs], np.float32)
        d["template_spring_limited"] = _cat([s[3] for s in self.springs], np.uint8)
        if self.wind_plan is not None:
            d.update(self.wind_plan.model_arrays())
        return d

    def template_positions(self) -> dict[str, tuple[str, np.ndarray]]:
        """Model field -> (entity, concatenated template positions) of every world rest pose."""
        tpl, lat = self.templates, self.lattices
        cat = lambda arrays: _cat(arrays, np.float32)
        return {"particle_rest": ("particle", cat([la.particle_rest for la in lat])),
                "branch_vertex_rest": ("branch_vertex", cat([t.branch_vertex_rest for t in tpl])),
                "leaf_vertex_rest": ("leaf_vertex", cat([t.leaf_vertex_rest for t in tpl])),
                "bone_rest_head": ("bone", cat([t.bone_head for t in tpl])),
                "bone_rest_tail": ("bone", cat([t.bone_tail for t in tpl]))}

    def topology(self, leaf_rest: np.ndarray, branch_rest: np.ndarray) -> Topology:
        """The topology of what the frames show: the tile's own trees (every tree without tiles),
        numbered as in the whole forest (trees, leaves, voxel particles); its triangles index its
        own vertex arrays. ``leaf_rest``, ``branch_rest``: every simulated vertex's rest pose."""
        f, whole = self.forest, self.whole_tree_start
        out_start = {"leaf_vertex": 0, "branch_vertex": 0}
        leaf_tris, branch_tris, leaf_of_vertex, leaf_particle, branch_particle = [], [], [], [], []
        for tree in np.flatnonzero(self.tree_output):
            t, la, g = f.templates[f.tree_template[tree]], self.lattices[self.tree_variant[tree]], self.tree_global[tree]
            base = whole["particle"][g]
            leaf_tris.append(t.leaf_triangles + out_start["leaf_vertex"])
            branch_tris.append(t.branch_triangles + out_start["branch_vertex"])
            out_start["leaf_vertex"] += len(t.leaf_vertex_rest)
            out_start["branch_vertex"] += len(t.branch_vertex_rest)
            leaf_of_vertex.append(t.leaf_vertex_leaf + whole["leaf"][g])
            leaf_particle.append(la.leaf_vertex_particle + base)
            branch_particle.append(la.bone_tip_particle[t.branch_vertex_bones[:, 0]] + base)
        lv, bv = self.output_rows("leaf_vertex"), self.output_rows("branch_vertex")
        pick = lambda a, rows: a if rows is None else a[rows]
        trees = self.tree_output
        return Topology(
            leaf_triangles=np.concatenate(leaf_tris).astype(np.int32),
            branch_triangles=np.concatenate(branch_tris).astype(np.int32),
            leaf_rest_positions=pick(leaf_rest, lv), branch_rest_positions=pick(branch_rest, bv),
            leaf_vertex_tree=pick(self.tree_global[self.leaf_vertices.element_tree], lv),
            branch_vertex_tree=pick(self.tree_global[self.branch_vertices.element_tree], bv),
            leaf_vertex_leaf=np.concatenate(leaf_of_vertex).astype(np.int32),
            leaf_vertex_particle=np.concatenate(leaf_particle).astype(np.int32),
            leaf_vertex_petiole=np.concatenate([f.templates[k].leaf_vertex_petiole
                                                for k in f.tree_template[trees]]).astype(np.uint8),
            branch_vertex_particle=np.concatenate(branch_particle).astype(np.int32),
            tree_template=f.tree_template[trees], tree_transform=f.tree_transform[trees],
            tree_index=self.tree_global[trees],
        )

    def stats(self) -> dict:
        f = self.forest
        return {
            "fidelity": self.scene.scene.fidelity,
            "trees": f.tree_count,
            "templates": [dict(name=t.name, **t.counts(), lattice=la.stats()) for t, la in zip(f.templates, self.lattices)],
            "leaf_vertices": self.leaf_vertices.count,
            "branch_vertices": self.branch_vertices.count,
            "voxel_particles": self.particles.count,
            "bones": self.bones.count,
            "dt": self.scene.dt,
            "leaf_substeps": self.leaf_substeps,
            "winds": self._wind_stats(),
            **({"lod": {"trees_per_level": np.bincount(self.tree_level, minlength=self.scene.lod.max_level + 1).tolist(),
                        "tree_level": self.tree_level.tolist()}} if self.scene.lod.enabled else {}),
        }

    def _wind_stats(self) -> list[dict]:
        p = self.wind_plan
        if p is None:
            return []
        lo, hi = self.tree_box
        out = []
        curves = self.scene.curve_imports()
        for w, path in enumerate(p.paths):
            inside = np.all((hi >= p.space_lo[w]) & (lo <= p.space_hi[w]), axis=1)
            curve = curves.get(w)
            out.append({"index": w, "length": round(path.length, 3),
                        **({"curve": self.scene.wind[w].curve, "curve_prim": curve.prim, "curve_kind": curve.source_kind,
                            "curve_points": len(curve.points), "curve_deviation_cm": round(100 * curve.deviation, 2)}
                           if curve else {}),
                        "slots": int(sum(s.slots for s in p.segments if s.wind == w)), "needed": p.needed[w],
                        "space_lo": p.space_lo[w].tolist(), "space_size": (p.space_hi[w] - p.space_lo[w]).tolist(),
                        "cells": int(p.space_cell_start[w + 1] - p.space_cell_start[w]),
                        "cell_edge": float(p.space_edge[w]), "trees_inside": int(inside.sum())})
        return out


def memory_estimate(dims: dict) -> dict[str, int]:
    """Bytes the Model and State take on a backend, per group, from their declarations."""
    from .model import Model, State
    out: dict[str, int] = {}
    for cls in (Model, State):
        for group, nbytes in cls.memory(dims).items():
            out[group] = out.get(group, 0) + nbytes
    return out


def largest_buffer(dims: dict) -> tuple[str, int]:
    from .model import Model, State
    return max(((name, f.nbytes(dims)) for cls in (Model, State) for name, f in cls.FIELDS.items()), key=lambda x: x[1])
