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


def noise_advance(rt: Runtime, count, seed, step, sections, gain, section_zero, section_pole,
                  noise_state, noise_value) -> None:
    rt.launch(rt.kernel("noise", "noise_advance"), count, np.uint32(seed), np.uint32(step), np.int32(sections),
              np.float32(gain), section_zero, section_pole, noise_state, noise_value)


def lattice_integrate(rt: Runtime, count, dt, k_link, k_tether, damping, noise_amplitude, particle_tree,
                      tree_particle_start, tree_template_particle_start, tree_h, template_neighbors,
                      template_pinned, particle_rest, noise_value, force_big, pos_in, vel_in,
                      pos_out, vel_out, accel_out) -> None:
    rt.launch(rt.kernel("lattice", "lattice_integrate"), count, np.float32(dt), np.float32(k_link),
              np.float32(k_tether), np.float32(damping), np.float32(noise_amplitude), particle_tree,
              tree_particle_start, tree_template_particle_start, tree_h, template_neighbors, template_pinned,
              particle_rest, noise_value, force_big, pos_in, vel_in, pos_out, vel_out, accel_out)
