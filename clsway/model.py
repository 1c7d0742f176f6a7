"""The simulation's data, declared once: the :class:`Model` (what never changes after the build,
uploaded once), the :class:`State` (what changes every step) and the :class:`Params` (scalars,
with the fidelity mode resolved once).

Field names are the kernels' parameter names, which bind to them by name. Layout: every entity
(voxel particle, bone, branch vertex, leaf, leaf vertex, gust node) has forest-wide arrays, tree
after tree; what trees of one template share (neighbour tables, springs, skin weights,
registrations) is stored once per template (``template_*`` arrays, concatenated over templates).
A kernel finds an element's template entry through ``tree_<entity>_start`` and
``tree_template_<entity>_start`` (``template_index`` in kernels/common.h).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .constants import GUST_CORNERS, NEIGHBOR_COUNT, SKIN_BONES
from .fields import Arrays, Field

f32, i32, u32, u8 = np.float32, np.int32, np.uint32, np.uint8

# The dimensions of a built simulation (its dims table):
#   trees; particles, lattice_blocks (LATTICE_LANES particles of one tree each), bones,
#   branch_vertices, leaves, leaf_vertices, gust_nodes (forest-wide);
#   template_particles, template_lattice_blocks, template_bones, template_branch_vertices,
#   template_leaves, template_leaf_vertices, template_springs (over all templates); gust_template_particles
#   (template_particles with gusts on, else 0); noise_sections, noise_taps (sections + 1),
#   noise_rank; paths (winds), path_samples, segments, wind_slots, cells, cell_rows (rows of cells
#   along x), scan_blocks;
#   contact_bones, contact_leaf_vertices, contact_branch_vertices (bones, leaf and branch vertices
#   with contacts on, else 0), contact_cells, contact_entries, contact_scan_blocks; watch_blocks
#   (blocks of WATCH_BLOCK rows of the largest entity the frame's health check reads);
#   flutter_samples (the leaves' flutter signal, one sample a step).
DIMENSIONS = ("trees", "particles", "template_particles", "lattice_blocks", "template_lattice_blocks", "bones",
              "template_bones", "branch_vertices", "template_branch_vertices", "leaves", "template_leaves", "leaf_vertices",
              "template_leaf_vertices",
              "template_springs", "gust_nodes", "gust_template_particles", "noise_sections", "noise_taps", "noise_rank",
              "paths", "path_samples", "segments", "wind_slots", "cells", "cell_rows", "scan_blocks",
              "contact_bones", "contact_leaf_vertices", "contact_branch_vertices", "contact_cells", "contact_entries",
              "contact_scan_blocks", "watch_blocks", "flutter_samples")


def dims(**sizes) -> dict[str, int]:
    """A dims table: the given sizes, every other dimension 0 (partial models for tests and tools)."""
    unknown = set(sizes) - set(DIMENSIONS)
    if unknown:
        raise KeyError(f"no dimension {sorted(unknown)[0]!r}")
    return {d: int(sizes.get(d, 0)) for d in DIMENSIONS}


class Model(Arrays):
    """What never changes after the build: uploaded once."""
    # trees
    tree_transform = Field(("trees", 12), f32, "m", "row-major 3x4 template frame -> world", "forest")
    tree_scale = Field(("trees",), f32, "", "uniform scale of each tree", "forest")
    tree_h = Field(("trees",), f32, "m", "voxel edge of each tree's lattice (its variant's, times its scale)", "forest")
    tree_particle_radius = Field(("trees",), f32, "m", "wind-hit radius of a voxel particle: half the full-resolution "
                                 "voxel edge, at every level of detail", "forest")
    tree_link_scale = Field(("trees",), f32, "", "multiplier of lattice.k_link: 1, or 4^-L at level of detail L "
                            "(the same stiffness per metre)", "lattice", fill=1.0)
    tree_noise_scale = Field(("trees",), f32, "", "multiplier of noise.amplitude: 1, or a coarser level's (clsway.lod)",
                             "lattice", fill=1.0)
    tree_leaves_carried = Field(("trees",), u8, "", "1 where a coarser level of detail carries the leaves with their twigs",
                                "forest")
    tree_leaf_lanes = Field(("trees",), u8, "", "1 where every leaf of the tree's template has one topology (vertex count, "
                            "springs, weights, petiole row): 8 consecutive leaves step as the lanes of vectors", "leaves")
    tree_key = Field(("trees",), u32, "", "the tree's index in the whole forest: keys its noise, so that a tile of trees "
                     "draws the numbers the whole forest does", "noise")
    # voxel particles
    particle_tree = Field(("particles",), i32, "", "tree of each voxel particle", "lattice")
    tree_particle_start = Field(("trees+1",), i32, "", "first particle of each tree (and the total)", "lattice")
    tree_template_particle_start = Field(("trees",), i32, "", "first template particle of the tree's template", "lattice")
    template_particle_neighbors = Field(("template_particles", NEIGHBOR_COUNT), i32, "",
                                        "template-local neighbour per lattice.NEIGHBOR_OFFSETS, -1 where absent", "lattice")
    lattice_block_tree = Field(("lattice_blocks",), i32, "", "tree of each lattice block", "lattice")
    tree_lattice_block_start = Field(("trees+1",), i32, "", "first lattice block (LATTICE_LANES particles) of each tree",
                                     "lattice")
    tree_template_lattice_block_start = Field(("trees",), i32, "", "first template lattice block of the tree's template",
                                              "lattice")
    template_lattice_block_first = Field(("template_lattice_blocks", NEIGHBOR_COUNT), i32, "",
                                         "per block and slot: template-local neighbour of lane 0 where the lanes' run on, "
                                         "else LATTICE_BLOCK_GATHER", "lattice")
    template_lattice_block_present = Field(("template_lattice_blocks", NEIGHBOR_COUNT), np.uint16, "",
                                           "per block and slot: bit e set where lane e has that neighbour", "lattice")
    template_particle_pinned = Field(("template_particles",), u8, "", "1 for the pinned bottom layer", "lattice")
    particle_rest = Field(("particles", 3), f32, "m", "world rest positions", "lattice")
    particle_rest_link = Field(("particles", 3), f32, "m", "link sum (Pf_m / k_link) of the nominal rest lengths on the rest pose",
                               "lattice")
    particle_key = Field(("particles",), u32, "", "noise key: corner index in the tree's dense box", "noise")
    # noise filters (one design for both banks)
    noise_zero = Field(("noise_sections",), f32, "", "zero of each filter section (z-plane)", "noise")
    noise_pole = Field(("noise_sections",), f32, "", "pole of each filter section", "noise")
    noise_state_factor = Field(("noise_taps", "noise_rank"), f32, "", "L with L L^T ~ the stationary state covariance", "noise")
    # gust grid (zero-sized without gusts)
    gust_node_tree = Field(("gust_nodes",), i32, "", "tree of each gust node", "noise")
    gust_node_key = Field(("gust_nodes",), u32, "", "noise key of each gust node (its index in its tree)", "noise")
    tree_gust_node_start = Field(("trees+1",), i32, "", "first gust node of each tree", "noise")
    template_particle_gust_node = Field(("gust_template_particles", GUST_CORNERS), i32, "",
                                        "tree-local gust nodes around each particle", "noise")
    template_particle_gust_weight = Field(("gust_template_particles", GUST_CORNERS), f32, "",
                                          "their trilinear weights", "noise")
    # bones and branch vertices
    bone_tree = Field(("bones",), i32, "", "tree of each bone", "branches")
    tree_bone_start = Field(("trees+1",), i32, "", "first bone of each tree", "branches")
    tree_template_bone_start = Field(("trees",), i32, "", "first template bone of the tree's template", "branches")
    template_bone_parent = Field(("template_bones",), i32, "", "template-local parent bone, -1 for the root", "branches")
    template_bone_tip_particle = Field(("template_bones",), i32, "", "template-local voxel particle of each bone tip", "branches")
    template_bone_tip_R = Field(("template_bones",), f32, "m", "rest distance of the tip to it (template frame)", "branches")
    bone_rest_head = Field(("bones", 3), f32, "m", "world rest heads", "branches")
    bone_rest_tail = Field(("bones", 3), f32, "m", "world rest tails (the end effectors)", "branches")
    template_bone_radius = Field(("template_bones",), f32, "m", "capsule radius of each bone (template frame)", "contacts")
    branch_vertex_tree = Field(("branch_vertices",), i32, "", "tree of each branch vertex", "branches")
    tree_branch_vertex_start = Field(("trees+1",), i32, "", "first branch vertex of each tree", "branches")
    tree_template_branch_vertex_start = Field(("trees",), i32, "", "first template branch vertex of the tree's template", "branches")
    template_branch_vertex_bones = Field(("template_branch_vertices", SKIN_BONES), i32, "", "template-local skin bones", "branches")
    template_branch_vertex_weights = Field(("template_branch_vertices", SKIN_BONES), f32, "", "skin weights (rows sum to 1)", "branches")
    template_branch_vertex_anchor = Field(("template_branch_vertices",), f32, "", "share of the rest position kept (the "
                                          "trunk rooted at the ground: 1 there, 0 from bones.root_height up)", "branches")
    branch_vertex_rest = Field(("branch_vertices", 3), f32, "m", "world rest positions", "branches")
    # leaves and leaf vertices
    leaf_tree = Field(("leaves",), i32, "", "tree of each leaf", "leaves")
    tree_leaf_start = Field(("trees+1",), i32, "", "first leaf of each tree", "leaves")
    tree_template_leaf_start = Field(("trees",), i32, "", "first template leaf of the tree's template", "leaves")
    template_leaf_vertex_start = Field(("template_leaves+1",), i32, "",
                                       "first vertex of each template leaf, in the concatenated template vertex arrays", "leaves")
    template_leaf_bone = Field(("template_leaves",), i32, "", "template-local bone each leaf grows on", "leaves")
    leaf_vertex_tree = Field(("leaf_vertices",), i32, "", "tree of each leaf vertex", "leaves")
    tree_leaf_vertex_start = Field(("trees+1",), i32, "", "first leaf vertex of each tree", "leaves")
    tree_template_leaf_vertex_start = Field(("trees",), i32, "", "first template leaf vertex of the tree's template", "leaves")
    template_leaf_vertex_particle = Field(("template_leaf_vertices",), i32, "", "template-local voxel particle of each vertex", "leaves")
    template_leaf_vertex_R = Field(("template_leaf_vertices",), f32, "m", "rest distance to it (template frame)", "leaves")
    template_leaf_vertex_leaf = Field(("template_leaf_vertices",), i32, "", "template-local leaf of each vertex", "leaves")
    template_leaf_vertex_petiole = Field(("template_leaf_vertices",), u8, "", "1 on the petiole row", "leaves")
    template_leaf_vertex_across = Field(("template_leaf_vertices",), f32, "", "place across the leaf, -1 .. 1 (0 on the midrib): "
                                        "the twist's lever", "leaves")
    template_leaf_normal = Field(("template_leaves", 3), f32, "", "unit rest normal of each leaf (template frame)", "leaves")
    flutter_table = Field(("flutter_samples",), f32, "", "the flutter signal: unit RMS, one sample a step, periodic", "leaves")
    template_spring_start = Field(("template_leaf_vertices+1",), i32, "", "springs of each vertex (each spring seen from both ends)", "leaves")
    template_spring_other = Field(("template_springs",), i32, "", "template-local vertex at the spring's other end", "leaves")
    template_spring_weight = Field(("template_springs",), f32, "", "weight w: k = k0 (k_tip + (k_petiole - k_tip) w)", "leaves")
    template_spring_limited = Field(("template_springs",), u8, "", "1 for the springs the strain limiter holds (structural, shear)", "leaves")
    leaf_vertex_rest = Field(("leaf_vertices", 3), f32, "m", "world rest positions", "leaves")
    # wind: paths, pool segments, collision spaces (zero-sized without wind)
    segment_path = Field(("segments",), i32, "", "wind of each pool segment (one per wind and stage)", "wind")
    segment_stage = Field(("segments",), i32, "", "stage of each segment, 0 = stage 1", "wind")
    segment_decay = Field(("segments",), f32, "m/s^2", "linear speed loss", "wind")
    segment_life = Field(("segments",), i32, "steps", "lifetime", "wind")
    segment_follow = Field(("segments",), i32, "", "1: directions in the path's frame; 0: in world space", "wind")
    wind_segment = Field(("wind_slots",), i32, "", "segment of each slot", "wind")
    wind_path = Field(("wind_slots",), i32, "", "wind of each slot", "wind")
    path_start = Field(("paths+1",), i32, "", "first table entry of each wind's path", "wind")
    path_spacing = Field(("paths",), f32, "m", "arc length between table entries", "wind")
    path_pos = Field(("path_samples", 3), f32, "m", "path positions every path_spacing", "wind")
    path_tangent = Field(("path_samples", 3), f32, "", "unit tangents there", "wind")
    path_radius = Field(("paths",), f32, "m", "wind particle radius", "wind")
    path_coupling = Field(("paths",), f32, "1/s", "c: a hit changes the voxel particle's velocity by c dt (v_wind - v)", "wind")
    path_drag = Field(("paths",), f32, "s^2/m^2", "improved: a hit's weight is |v_wind|^2 times this (DRAG_REFERENCE_SPEED^-2: drag grows as the square of the wind's speed); 0: weight 1 (paper)", "wind")
    space_lo = Field(("paths", 3), f32, "m", "collision space corner", "wind")
    space_inv_edge = Field(("paths",), f32, "1/m", "1 / cell edge", "wind")
    space_dims = Field(("paths", 3), i32, "cells", "cells along x, y, z", "wind")
    space_cell_start = Field(("paths+1",), i32, "", "first cell of each wind's space", "wind")
    # contacts: the forest-wide capsule grid
    contact_grid_lo = Field((3,), f32, "m", "grid corner, a multiple of the cell edge", "contacts")
    contact_grid_dims = Field((3,), i32, "cells", "cells along x, y, z", "contacts")


class State(Arrays):
    """What changes every step."""
    particle_pos = Field(("particles", 3), f32, "m", "voxel particle positions", "lattice", double=True)
    particle_vel = Field(("particles", 3), f32, "m/s", "voxel particle velocities", "lattice", double=True)
    particle_accel = Field(("particles", 3), f32, "m/s^2", "a_vp = dv/dt of the last step", "lattice")
    particle_force_big = Field(("particles", 3), f32, "m/s^2", "F_big: the wind's force per unit mass", "lattice")
    particle_force_norm = Field(("particles",), f32, "m/s^2", "|F_big|, for the frame (collide_force_norm)", "wind",
                                scratch=True)
    tree_push = Field(("trees",), i32, "m/s^2 / TREE_PUSH_QUANTUM", "sum of |F_big| over the tree's voxel particles, this step",
                      "wind", scratch=True)
    noise_state = Field(("particles", 3, "noise_taps"), f32, "", "filter state per particle and axis", "noise")
    noise_value = Field(("particles", 3), f32, "", "the noise interval's unit-variance sample", "noise")
    noise_prev = Field(("particles", 3), f32, "", "the sample before it (the lattice interpolates between the two)", "noise")
    gust_state = Field(("gust_nodes", 3, "noise_taps"), f32, "", "filter state per gust node and axis", "noise")
    gust_value = Field(("gust_nodes", 3), f32, "", "the noise interval's unit-variance gust sample", "noise")
    gust_prev = Field(("gust_nodes", 3), f32, "", "the sample before it", "noise")
    tip_pos = Field(("bones", 3), f32, "m", "bone tips (end effectors)", "branches")
    tip_vel = Field(("bones", 3), f32, "m/s", "their velocities", "branches")
    tip_target = Field(("bones", 3), f32, "m", "predicted tip, then the IK tail target", "branches")
    tip_home = Field(("bones", 3), f32, "m", "rest tip moved by its voxel particle's displacement", "branches")
    bone_sum = Field(("bones", 4), f32, "m", "IK: sum and count of children's heads", "branches", scratch=True)
    bone_head = Field(("bones", 3), f32, "m", "solved bone heads", "branches")
    bone_matrix = Field(("bones", 12), f32, "m", "row-major 3x4 SSD transform, rest world -> now", "branches",
                        double=True, keep_previous=True)
    branch_vertex_pos = Field(("branch_vertices", 3), f32, "m", "skinned branch vertices", "branches")
    leaf_vertex_pos = Field(("leaf_vertices", 3), f32, "m", "leaf vertex positions", "leaves", double=True)
    leaf_vertex_vel = Field(("leaf_vertices", 3), f32, "m/s", "leaf vertex velocities", "leaves", double=True)
    leaf_driver = Field(("leaves",), i32, "", "forest index of each leaf's driver vertex, -1 for none", "leaves")
    leaf_drive = Field(("leaves", 3), f32, "m/s^2", "the driver's force per unit mass", "leaves")
    leaf_flutter = Field(("leaves", 3), f32, "m/s^2", "the wind's flap of each leaf (on every vertex off the petiole row)", "leaves")
    leaf_flutter_twist = Field(("leaves", 3), f32, "m/s^2", "its twist (times each vertex's place across the leaf)", "leaves")
    wind_birth = Field(("wind_slots",), i32, "steps", "birth wind step, -1 for a dead or unborn slot", "wind")
    wind_pos = Field(("wind_slots", 3), f32, "m", "wind particle positions", "wind")
    wind_dir = Field(("wind_slots", 3), f32, "", "unit direction (in the path's frame, or the world's)", "wind")
    wind_vel = Field(("wind_slots", 3), f32, "m/s", "velocity of the last step, 0 when dead", "wind")
    wind_speed0 = Field(("wind_slots",), f32, "m/s", "speed at birth", "wind")
    wind_arc = Field(("wind_slots",), f32, "m", "arc length along the path", "wind")
    wind_gust = Field(("wind_slots",), f32, "", "gust factor at birth: multiplies the push (improved)", "wind", fill=1.0)
    segment_unborn = Field(("segments", 2), i32, "particles", "births dropped (slot alive), splits orphaned (parent gone)", "wind")
    wind_cell = Field(("wind_slots",), i32, "", "collision cell of each slot, -1 if not binned", "wind", scratch=True)
    cell_count = Field(("cells",), i32, "", "binning counts (0 between steps)", "wind", scratch=True)
    cell_start = Field(("cells+1",), i32, "", "first entry of each cell", "wind", scratch=True)
    cell_wind = Field(("wind_slots", 8), f32, "m, m/s", "binned wind particles grouped by cell: position, 0, velocity, weight", "wind", scratch=True)
    cell_near = Field(("cells",), u8, "", "1 where the 3x3x3 cells around a cell hold a wind particle", "wind", scratch=True)
    scan_block_sum = Field(("scan_blocks",), i32, "", "wind particles per scan block", "wind", scratch=True)
    # contacts: resolved per frame from the above, never read back by the dynamics
    bone_capsule = Field(("contact_bones", 8), f32, "m", "capsule head xyz, radius, tail xyz, 0", "contacts", scratch=True)
    contact_cell_count = Field(("contact_cells",), i32, "", "capsules per grid cell (0 between frames)", "contacts", scratch=True)
    contact_cell_start = Field(("contact_cells+1",), i32, "", "first entry of each cell", "contacts", scratch=True)
    contact_cell_entry = Field(("contact_entries",), i32, "", "bones grouped by cell", "contacts", scratch=True)
    contact_scan_sum = Field(("contact_scan_blocks",), i32, "", "entries per scan block", "contacts", scratch=True)
    bone_contact_push = Field(("contact_bones", 3), f32, "m", "summed pushes out of other trees' capsules", "contacts", scratch=True)
    bone_contact_pairs = Field(("contact_bones",), i32, "", "intersecting capsules of other trees (each pair once)", "contacts", scratch=True)
    leaf_vertex_contact_pos = Field(("contact_leaf_vertices", 3), f32, "m", "leaf vertices as the frame shows them", "contacts", scratch=True)
    leaf_vertex_contact = Field(("contact_leaf_vertices",), i32, "", "1 where the vertex, moved with its twig's push, lay in a (pushed) capsule", "contacts", scratch=True)
    branch_vertex_contact_pos = Field(("contact_branch_vertices", 3), f32, "m", "branch vertices as the frame shows them", "contacts", scratch=True)
    # the frame's health check (NaN, inf, speed), per block of rows of the field checked
    watch_block_norm2 = Field(("watch_blocks",), f32, "m^2/s^2 or m^2", "largest squared row norm of the block's finite rows",
                              "watchdog", scratch=True)
    watch_block_bad = Field(("watch_blocks", 2), i32, "rows", "rows holding NaN/inf, and the first of them (-1: none)",
                            "watchdog", scratch=True)


def param(dtype, unit: str, doc: str, default=0):
    return field(default=default, metadata={"dtype": dtype, "unit": unit, "doc": doc})


@dataclass(frozen=True)
class Params:
    """Every scalar the kernels take that is fixed for a run, with the fidelity resolved once:
    under ``fidelity = "paper"`` each of the project's additions is off here (see docs/method.md)."""
    dt: float = param(f32, "s", "simulation step")
    seed: int = param(u32, "", "master seed (scene.seed)")
    lattice_k_link: float = param(f32, "1/s^2", "Pf_m stiffness")
    lattice_k_tether: float = param(f32, "1/s^2", "pull towards rest (improved only)")
    lattice_damping: float = param(f32, "1/s", "voxel particle damping")
    noise_amplitude: float = param(f32, "m/s^2", "std of the noise force")
    gust_amplitude: float = param(f32, "m/s^2", "std of the gust force (0: no gust bank)")
    noise_sections: int = param(i32, "", "filter sections")
    noise_rank: int = param(i32, "", "rank of the stationary start's factor")
    noise_gain: float = param(f32, "", "input gain for unit output variance")
    noise_stride: int = param(int, "steps", "steps per noise sample (host only; 1 in paper fidelity)", 1)
    drive_r_min: float = param(f32, "voxel edges", "R clamp of F = a/R (improved); 0: the paper's F = 0 at R = 0")
    bone_damping: float = param(f32, "1/s", "bone tip damping")
    bone_return_rate: float = param(f32, "1/s", "tip pull towards its moved rest (improved only)")
    bone_keep_length: int = param(i32, "", "1: IK keeps bone lengths (improved); 0: bones stretch")
    leaf_k0: float = param(f32, "1/s^2", "leaf spring stiffness scale")
    leaf_k_petiole: float = param(f32, "", "relative stiffness at the petiole row")
    leaf_k_tip: float = param(f32, "", "relative stiffness at the tip row")
    leaf_d0: float = param(f32, "1/s", "leaf damper scale")
    leaf_d_petiole: float = param(f32, "", "relative damping at the petiole row")
    leaf_d_tip: float = param(f32, "", "relative damping at the tip row")
    leaf_tie: float = param(f32, "", "petiole tie in units of the petiole springs (improved only)")
    leaf_strain_limit: float = param(f32, "", "largest relative stretch of a triangle edge (improved only; 0: off)")
    leaf_petiole_slack: float = param(f32, "m", "largest petiole-to-twig gap (improved only; < 0: off)", -1.0)
    leaf_limit_iterations: int = param(i32, "", "Gauss-Seidel passes of the strain limiter")
    leaf_hold: float = param(f32, "1/s^2", "pull of non-petiole leaf vertices towards their carried rest (improved only)")
    leaf_flutter_gain: float = param(f32, "", "flutter per unit |F_big| (improved, with a wind, only)")
    leaf_flutter_max: float = param(f32, "m/s^2", "the flutter's soft ceiling", 1.0)
    leaf_flutter_crown: float = param(f32, "", "share of its crown's mean push every leaf's flutter adds")
    flutter_samples: int = param(i32, "steps", "length of the flutter table")
    leaf_substeps: int = param(int, "", "leaf substeps per step (host only)", 1)
    settle_iterations: int = param(int, "", "equilibrium iterations before the first step (host only; improved only)")
    settle_steps: int = param(int, "steps", "steps simulated before step 0, unseen (host only; improved only)")
    wind_in_steps: int = param(int, "steps", "damped steps before the settle's, unseen (host only; improved with a wind only)")
    cell_total: int = param(i32, "cells", "collision cells over all winds")
    scan_block_size: int = param(i32, "cells", "cells per scan block")
    path_count: int = param(i32, "", "winds")
    contacts: int = param(int, "", "1: contacts resolved every frame (host only; improved only)")
    contact_inv_edge: float = param(f32, "1/m", "1 / contact grid cell edge")
    contact_cell_total: int = param(i32, "cells", "contact grid cells")
    contact_scan_block_size: int = param(i32, "cells", "contact grid cells per scan block")
    contact_entry_capacity: int = param(i32, "entries", "(capsule, cell) entries the grid holds")

    @classmethod
    def declared(cls) -> dict[str, dict]:
        return {f.name: dict(f.metadata) for f in dataclasses.fields(cls)}

    @classmethod
    def from_scene(cls, scene, **derived) -> "Params":
        """The scene's scalars, with every improved-only term set to its paper value (0) under
        ``fidelity = "paper"``; ``derived`` adds what the build computed (noise filter, leaf
        substeps, wind grid sizes)."""
        paper = scene.scene.fidelity == "paper"
        improved = lambda value: 0.0 if paper else value
        s = scene
        return cls(dt=s.dt, seed=int(s.scene.seed) & 0xFFFFFFFF,
                   lattice_k_link=s.lattice.k_link, lattice_k_tether=improved(s.lattice.k_tether),
                   lattice_damping=s.lattice.damping, noise_amplitude=s.noise.amplitude, noise_stride=s.noise_stride,
                   gust_amplitude=improved(s.noise.gust_amplitude), drive_r_min=improved(s.leaves.r_min),
                   bone_damping=s.bones.damping, bone_return_rate=improved(s.bones.return_rate),
                   bone_keep_length=0 if paper else 1, leaf_k0=s.leaves.stiffness, leaf_k_petiole=s.leaves.k_petiole,
                   leaf_k_tip=s.leaves.k_tip, leaf_d0=s.leaves.damping, leaf_d_petiole=s.leaves.d_petiole,
                   leaf_d_tip=s.leaves.d_tip, leaf_tie=improved(s.leaves.tie),
                   leaf_strain_limit=improved(s.leaves.strain_limit),
                   leaf_petiole_slack=-1.0 if paper else s.leaves.petiole_slack,
                   leaf_limit_iterations=s.leaves.limit_iterations, leaf_hold=improved(s.leaves.hold),
                   leaf_flutter_gain=improved(s.leaves.flutter) if s.wind else 0.0, leaf_flutter_max=s.leaves.flutter_max,
                   leaf_flutter_crown=s.leaves.flutter_crown,
                   settle_iterations=0 if paper else s.lattice.settle_iterations,
                   settle_steps=s.settle_steps, wind_in_steps=s.wind_in_steps, **derived)
