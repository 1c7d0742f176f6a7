"""Reference for kernels/lattice.cl, in float64; and the lattice's energy (physics tests)."""
from __future__ import annotations

import numpy as np

from ..constants import LINK_FIRM, NEIGHBOR_COUNT
from ..lattice import NEIGHBOR_REST


def _template_index(count, particle_tree, tree_particle_start, tree_template_particle_start):
    tree = np.asarray(particle_tree)[:count]
    base = np.asarray(tree_particle_start)[tree]
    return tree, base, np.asarray(tree_template_particle_start)[tree] + np.arange(count) - base


def _nominal_rest(tree, tree_h) -> np.ndarray:
    """(n,26) float64: h {1, sqrt2, sqrt3} per link (NEIGHBOR_OFFSETS' order, the kernel's three
    classes), rounded as the kernel rounds them: float32 h times the float32 class length."""
    return (np.asarray(tree_h, np.float32)[tree][:, None] * NEIGHBOR_REST).astype(np.float64)


def link_law(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(push, potential) of one link at d = |r| / L, per k_link L and k_link L^2: the paper's
    (1 - d) / d and d - 1 - ln d at and above LINK_FIRM; below it the push grows on linearly at
    its slope there (1 / LINK_FIRM^2), the potential its integral (kernels/lattice.cl)."""
    d = np.asarray(d, np.float64)
    F = LINK_FIRM
    reach = F * (2.0 - F)
    firm = d < F
    safe = np.where(firm, F, d)
    push = np.where(firm, (reach - d) / F ** 2, (1.0 - safe) / safe)
    potential = np.where(firm, F - 1.0 - np.log(F) + (reach * (F - d) - 0.5 * (F * F - d * d)) / F ** 2,
                         safe - 1.0 - np.log(safe))
    return push, potential


def link_sum(count, particle_tree, tree_particle_start, tree_template_particle_start, template_particle_neighbors,
             tree_h, pos) -> np.ndarray:
    """(P,3) float64 Pf_m / k_link on every particle from its neighbours at ``pos``, with the
    nominal rest lengths (kernels/lattice.cl, link_force)."""
    tree, base, t = _template_index(count, particle_tree, tree_particle_start, tree_template_particle_start)
    x = np.asarray(pos, np.float64).reshape(-1, 3)
    nb = np.asarray(template_particle_neighbors).reshape(-1, NEIGHBOR_COUNT)[t]
    rest = _nominal_rest(tree, tree_h)
    f = np.zeros((count, 3))
    for k in range(NEIGHBOR_COUNT):
        has = nb[:, k] >= 0
        j = base[has] + nb[has, k]
        r = x[:count][has] - x[j]
        dist = np.linalg.norm(r, axis=1)
        ok = dist > 0
        L = rest[has, k][ok]
        push, _ = link_law(dist[ok] / L)
        f[np.flatnonzero(has)[ok]] += (L * push / dist[ok])[:, None] * r[ok]
    return f


def _particle_tree(count, tree_particle_start) -> np.ndarray:
    return (np.searchsorted(np.asarray(tree_particle_start), np.arange(count), side="right") - 1).astype(np.int32)


def lattice_rest_link(count, lattice_blocks, tree_particle_start, tree_template_particle_start,
                      template_particle_neighbors, lattice_block_tree, tree_lattice_block_start,
                      tree_template_lattice_block_start, template_lattice_block_first, template_lattice_block_present,
                      tree_h, particle_rest, particle_rest_link):
    """The kernel's blocks are how it loads; the sums are the same per particle."""
    particle_rest_link.reshape(-1, 3)[:count] = link_sum(count, _particle_tree(count, tree_particle_start), tree_particle_start,
                                                         tree_template_particle_start, template_particle_neighbors,
                                                         tree_h, particle_rest)


def link_force(count, k_link, particle_tree, tree_particle_start, tree_template_particle_start,
               template_particle_neighbors, tree_h, particle_rest_link, particle_pos) -> np.ndarray:
    """(P,3) float64 Pf_m on every particle: k_link (link sum now - link sum at rest)."""
    return k_link * (link_sum(count, particle_tree, tree_particle_start, tree_template_particle_start,
                              template_particle_neighbors, tree_h, particle_pos)
                     - np.asarray(particle_rest_link, np.float64).reshape(-1, 3)[:count])


def lattice_integrate(count, lattice_blocks, dt, lattice_k_link, lattice_k_tether, lattice_damping, noise_amplitude, gust_amplitude,
                      noise_blend, tree_particle_start, tree_template_particle_start,
                      template_particle_neighbors, lattice_block_tree, tree_lattice_block_start,
                      tree_template_lattice_block_start, template_lattice_block_first, template_lattice_block_present,
                      template_particle_pinned, tree_h, tree_link_scale, tree_noise_scale, particle_rest,
                      particle_rest_link, noise_prev, noise_value, tree_gust_node_start, template_particle_gust_node,
                      template_particle_gust_weight, gust_prev, gust_value, particle_force_big,
                      particle_pos, particle_vel, particle_pos_next, particle_vel_next, particle_accel):
    f64 = np.float64
    particle_tree = _particle_tree(count, tree_particle_start)
    tree, base, t = _template_index(count, particle_tree, tree_particle_start, tree_template_particle_start)
    x = np.asarray(particle_pos, f64).reshape(-1, 3)[:count]
    v = np.asarray(particle_vel, f64).reshape(-1, 3)[:count]
    rest = np.asarray(particle_rest, f64).reshape(-1, 3)[:count]
    w, keep = float(noise_blend), 1.0 - float(noise_blend)
    blend = lambda prev, value: keep * np.asarray(prev, f64).reshape(-1, 3) + w * np.asarray(value, f64).reshape(-1, 3)
    amplitude = (np.float32(noise_amplitude) * np.asarray(tree_noise_scale, np.float32)[tree]).astype(f64)[:, None]
    k_link = (np.float32(lattice_k_link) * np.asarray(tree_link_scale, np.float32)[tree]).astype(f64)[:, None]
    f = amplitude * blend(noise_prev, noise_value)[:count] \
        + np.asarray(particle_force_big, f64).reshape(-1, 3)[:count]
    if gust_amplitude > 0:
        node = np.asarray(tree_gust_node_start)[tree][:, None] + np.asarray(template_particle_gust_node)[t]
        weight = np.asarray(template_particle_gust_weight, f64)[t]
        f += float(gust_amplitude) * np.einsum("pc,pck->pk", weight, blend(gust_prev, gust_value)[node])
    f += link_force(count, k_link, particle_tree, tree_particle_start, tree_template_particle_start,
                    template_particle_neighbors, tree_h, particle_rest_link, particle_pos)
    f -= float(lattice_k_tether) * (x - rest)
    f -= float(lattice_damping) * v
    v_new = v + float(dt) * f
    x_new = x + float(dt) * v_new
    pinned = np.asarray(template_particle_pinned)[t] == 1
    x_new[pinned] = rest[pinned]
    v_new[pinned] = 0
    f[pinned] = 0
    particle_pos_next.reshape(-1, 3)[:count] = x_new
    particle_vel_next.reshape(-1, 3)[:count] = v_new
    particle_accel.reshape(-1, 3)[:count] = f


def energy(k_link, k_tether, particle_tree, tree_particle_start, tree_template_particle_start,
           template_particle_neighbors, tree_h, particle_rest, particle_rest_link, pos, vel, dt: float = 0.0) -> float:
    """Kinetic + link potential k L^2 (d - 1 - ln d) (link_law; each link once, nominal L) + the rest pose's
    round-off force's potential k f0.(x - X) + tether potential, per unit mass. With dt > 0,
    semi-implicit Euler's shadow energy H + (dt/2) v.F(x) (v: the velocity that produced x), which
    the integrator conserves to O(dt^2) where H itself oscillates."""
    count = len(particle_tree)
    tree, base, t = _template_index(count, particle_tree, tree_particle_start, tree_template_particle_start)
    x = np.asarray(pos, np.float64)
    X = np.asarray(particle_rest, np.float64)
    nb = np.asarray(template_particle_neighbors).reshape(-1, NEIGHBOR_COUNT)[t]
    rest = _nominal_rest(tree, tree_h)
    U = 0.0
    for k in range(NEIGHBOR_COUNT):
        has = np.flatnonzero(nb[:, k] >= 0)
        j = base[has] + nb[has, k]
        _, potential = link_law(np.linalg.norm(x[has] - x[j], axis=1) / rest[has, k])
        U += 0.5 * np.sum(k_link * rest[has, k] ** 2 * potential)  # each link seen from both ends
    f0 = np.asarray(particle_rest_link, np.float64).reshape(-1, 3)
    U += k_link * float(np.sum(f0 * (x - X)))
    U += 0.5 * k_tether * np.sum((x - X) ** 2)
    vel = np.asarray(vel, np.float64)
    shadow = 0.0
    if dt:
        force = link_force(count, k_link, particle_tree, tree_particle_start, tree_template_particle_start,
                           template_particle_neighbors, tree_h, particle_rest_link, x) - k_tether * (x - X)
        shadow = 0.5 * dt * float(np.sum(vel * force))
    return float(0.5 * np.sum(vel ** 2) + U + shadow)
