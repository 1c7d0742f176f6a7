"""Host wrappers: exactly one per kernel, named like it, inputs before outputs.

Each takes a :class:`clsway.runtime.Runtime` and device buffers and enqueues the kernel; they
never copy to the host. Shapes and units are documented in the kernel's ``.cl`` header.
"""
from __future__ import annotations

import numpy as np

from .runtime import Runtime


def forest_place(rt: Runtime, count, vertex_tree, tree_vertex_start, tree_template_start,
                 tree_transform, template_pos, world_pos) -> None:
    rt.launch(rt.kernel("forest", "forest_place"), count, vertex_tree, tree_vertex_start,
              tree_template_start, tree_transform, template_pos, world_pos)


def noise_init(rt: Runtime, count, seed, stream_base, sections, rank, particle_key, particle_tree, state_factor,
               noise_state) -> None:
    rt.launch(rt.kernel("noise", "noise_init"), count, np.uint32(seed), np.uint32(stream_base), np.int32(sections),
              np.int32(rank), particle_key, particle_tree, state_factor, noise_state)


def noise_advance(rt: Runtime, count, seed, stream_base, step, sections, gain, particle_key, particle_tree,
                  section_zero, section_pole, noise_state, noise_value) -> None:
    rt.launch(rt.kernel("noise", "noise_advance"), count, np.uint32(seed), np.uint32(stream_base), np.uint32(step),
              np.int32(sections), np.float32(gain), particle_key, particle_tree, section_zero, section_pole,
              noise_state, noise_value)


def lattice_integrate(rt: Runtime, count, dt, k_link, k_tether, damping, noise_amplitude, gust_amplitude,
                      particle_tree, tree_particle_start, tree_template_particle_start, template_neighbors,
                      template_pinned, particle_rest, noise_value, tree_gust_start, template_gust_node,
                      template_gust_weight, gust_value, force_big, pos_in, vel_in, pos_out, vel_out,
                      accel_out) -> None:
    rt.launch(rt.kernel("lattice", "lattice_integrate"), count, np.float32(dt), np.float32(k_link),
              np.float32(k_tether), np.float32(damping), np.float32(noise_amplitude), np.float32(gust_amplitude),
              particle_tree, tree_particle_start, tree_template_particle_start, template_neighbors, template_pinned,
              particle_rest, noise_value, tree_gust_start, template_gust_node, template_gust_weight, gust_value,
              force_big, pos_in, vel_in, pos_out, vel_out, accel_out)


def branches_drive(rt: Runtime, count, dt, r_min, damping, bone_tree, tree_bone_start, tree_template_bone_start,
                   tree_particle_start, tree_scale, tree_h, template_tip_particle, template_tip_R, particle_accel,
                   particle_pos, particle_rest, bone_rest_tail, tip_pos, tip_vel, tip_target, tip_home) -> None:
    rt.launch(rt.kernel("branches", "branches_drive"), count, np.float32(dt), np.float32(r_min), np.float32(damping),
              bone_tree, tree_bone_start, tree_template_bone_start, tree_particle_start, tree_scale, tree_h,
              template_tip_particle, template_tip_R, particle_accel, particle_pos, particle_rest, bone_rest_tail,
              tip_pos, tip_vel, tip_target, tip_home)


def branches_solve(rt: Runtime, count, dt, return_rate, keep_length, tree_bone_start, tree_template_bone_start,
                   template_bone_parent, bone_rest_head, bone_rest_tail, tip_home, tip_target, bone_sum,
                   tip_pos, tip_vel, bone_head, bone_matrix) -> None:
    rt.launch(rt.kernel("branches", "branches_solve"), count, np.float32(dt), np.float32(return_rate),
              np.int32(keep_length), tree_bone_start, tree_template_bone_start, template_bone_parent, bone_rest_head,
              bone_rest_tail, tip_home, tip_target, bone_sum, tip_pos, tip_vel, bone_head, bone_matrix,
              local_size=1)


def branches_skin(rt: Runtime, count, vertex_tree, tree_vertex_start, tree_template_vertex_start, tree_bone_start,
                  template_vertex_bones, template_vertex_weights, bone_matrix, vertex_rest, vertex_pos) -> None:
    rt.launch(rt.kernel("branches", "branches_skin"), count, vertex_tree, tree_vertex_start,
              tree_template_vertex_start, tree_bone_start, template_vertex_bones, template_vertex_weights,
              bone_matrix, vertex_rest, vertex_pos)


def leaves_drive(rt: Runtime, count, r_min, leaf_tree, tree_leaf_start, tree_template_leaf_start,
                 template_leaf_vertex_start, tree_vertex_start, tree_template_vertex_start, template_vertex_particle,
                 template_vertex_R, tree_particle_start, tree_scale, tree_h, particle_accel, leaf_driver,
                 leaf_drive) -> None:
    rt.launch(rt.kernel("leaves", "leaves_drive"), count, np.float32(r_min), leaf_tree, tree_leaf_start,
              tree_template_leaf_start, template_leaf_vertex_start, tree_vertex_start, tree_template_vertex_start,
              template_vertex_particle, template_vertex_R, tree_particle_start, tree_scale, tree_h, particle_accel,
              leaf_driver, leaf_drive)


def leaves_integrate(rt: Runtime, count, dt, alpha, step_dt, k0, k_petiole, k_tip, d0, d_petiole, d_tip, tie,
                     vertex_tree, tree_vertex_start, tree_template_vertex_start, tree_leaf_start,
                     tree_template_leaf_start, tree_bone_start, template_vertex_leaf,
                     template_vertex_petiole, template_leaf_bone, template_spring_start, template_spring_other,
                     template_spring_weight, bone_matrix_prev, bone_matrix, vertex_rest,
                     leaf_driver, leaf_drive, pos_in, vel_in, pos_out, vel_out) -> None:
    f32 = np.float32
    rt.launch(rt.kernel("leaves", "leaves_integrate"), count, f32(dt), f32(alpha), f32(step_dt), f32(k0),
              f32(k_petiole), f32(k_tip), f32(d0), f32(d_petiole), f32(d_tip), f32(tie), vertex_tree,
              tree_vertex_start, tree_template_vertex_start, tree_leaf_start, tree_template_leaf_start,
              tree_bone_start, template_vertex_leaf, template_vertex_petiole, template_leaf_bone,
              template_spring_start, template_spring_other, template_spring_weight,
              bone_matrix_prev, bone_matrix, vertex_rest, leaf_driver, leaf_drive, pos_in, vel_in, pos_out, vel_out)


def wind_emit(rt: Runtime, count, seed, segment, serial_base, step, slot_base, parent_base, children, parent_birth,
              dt, speed, speed_jitter, cos_cone, width, segment_wind, segment_stage, segment_decay, segment_follow,
              path_start, path_spacing, path_pos, path_tangent, wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc,
              wind_unborn) -> None:
    f32, i32 = np.float32, np.int32
    rt.launch(rt.kernel("wind", "wind_emit"), count, np.uint32(seed), i32(segment), np.uint32(serial_base), i32(step),
              i32(slot_base), i32(parent_base), i32(children), i32(parent_birth), f32(dt), f32(speed),
              f32(speed_jitter), f32(cos_cone), f32(width), segment_wind, segment_stage, segment_decay, segment_follow,
              path_start, path_spacing, path_pos, path_tangent, wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc,
              wind_unborn)


def wind_advance(rt: Runtime, count, step, dt, segment_wind, segment_decay, segment_life, segment_follow, slot_segment,
                 path_start, path_spacing, path_tangent, wind_birth, wind_pos, wind_dir, wind_speed0, wind_arc,
                 wind_vel) -> None:
    rt.launch(rt.kernel("wind", "wind_advance"), count, np.int32(step), np.float32(dt), segment_wind, segment_decay,
              segment_life, segment_follow, slot_segment, path_start, path_spacing, path_tangent, wind_birth, wind_pos, wind_dir,
              wind_speed0, wind_arc, wind_vel)


def collide_count(rt: Runtime, count, slot_wind, space_lo, space_inv_edge, space_dims, space_cell_start,
                  space_block_dims, space_block_start, wind_birth, wind_pos, wind_cell, cell_count,
                  block_occupied) -> None:
    rt.launch(rt.kernel("collide", "collide_count"), count, slot_wind, space_lo, space_inv_edge, space_dims,
              space_cell_start, space_block_dims, space_block_start, wind_birth, wind_pos, wind_cell, cell_count,
              block_occupied)


def collide_scan_blocks(rt: Runtime, count, cells, block_size, cell_count, block_sum) -> None:
    rt.launch(rt.kernel("collide", "collide_scan_blocks"), count, np.int32(cells), np.int32(block_size), cell_count,
              block_sum)


def collide_scan_cells(rt: Runtime, count, cells, block_size, cell_count, block_sum, cell_start) -> None:
    rt.launch(rt.kernel("collide", "collide_scan_cells"), count, np.int32(cells), np.int32(block_size), cell_count,
              block_sum, cell_start)


def collide_scatter(rt: Runtime, count, wind_cell, cell_start, cell_count, cell_entry) -> None:
    rt.launch(rt.kernel("collide", "collide_scatter"), count, wind_cell, cell_start, cell_count, cell_entry)


def collide_gather(rt: Runtime, count, winds, space_lo, space_inv_edge, space_dims, space_cell_start, wind_radius,
                   wind_coupling, space_block_dims, space_block_start, block_occupied, cell_start, cell_entry,
                   wind_pos, wind_vel, particle_tree, tree_h, particle_pos, particle_vel, force_big) -> None:
    rt.launch(rt.kernel("collide", "collide_gather"), count, np.int32(winds), space_lo, space_inv_edge, space_dims,
              space_cell_start, wind_radius, wind_coupling, space_block_dims, space_block_start, block_occupied,
              cell_start, cell_entry, wind_pos, wind_vel, particle_tree, tree_h, particle_pos, particle_vel, force_big)


def bench_copy(rt: Runtime, count, src, dst) -> None:
    rt.launch(rt.kernel("bench", "bench_copy"), count, src, dst, local_size=256)
