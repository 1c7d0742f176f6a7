"""Reference for kernels/lattice.cl (same arguments; returns pos_out, vel_out, accel_out)."""
from __future__ import annotations

import numpy as np


def lattice_integrate(dt, k_link, k_tether, damping, noise_amplitude, gust_amplitude, particle_tree,
                      tree_particle_start, tree_template_particle_start, template_neighbors, template_pinned,
                      particle_rest, noise_value, tree_gust_start, template_gust_node, template_gust_weight,
                      gust_value, force_big, pos_in, vel_in):
    f64 = np.float64
    tree = np.asarray(particle_tree)
    P = len(tree)
    base = np.asarray(tree_particle_start)[tree]
    t = np.asarray(tree_template_particle_start)[tree] + np.arange(P) - base
    x, v = np.asarray(pos_in, f64), np.asarray(vel_in, f64)
    f = noise_amplitude * np.asarray(noise_value, f64) + np.asarray(force_big, f64)
    if gust_amplitude > 0:
        node = np.asarray(tree_gust_start)[tree][:, None] + np.asarray(template_gust_node)[t]
        w = np.asarray(template_gust_weight, f64)[t]
        f += gust_amplitude * np.einsum("pc,pck->pk", w, np.asarray(gust_value, f64)[node])
    X = np.asarray(particle_rest, np.float32)
    nb = np.asarray(template_neighbors)[t]
    for k in range(26):
        has = nb[:, k] >= 0
        j = base[has] + nb[has, k]
        r = x[has] - x[j]
        dist = np.linalg.norm(r, axis=1)
        ok = dist > 0
        rest = np.linalg.norm(X[has][ok] - X[j][ok], axis=1).astype(f64)
        d = dist[ok] / rest
        f[np.flatnonzero(has)[ok]] += (k_link * rest * (1 - d) / d / dist[ok])[:, None] * r[ok]
    f -= k_tether * (x - np.asarray(particle_rest, f64))
    f -= damping * v
    v_new = v + dt * f
    x_new = x + dt * v_new
    pinned = np.asarray(template_pinned)[t] == 1
    x_new[pinned] = np.asarray(particle_rest, f64)[pinned]
    v_new[pinned] = 0
    f[pinned] = 0
    return x_new.astype(np.float32), v_new.astype(np.float32), f.astype(np.float32)


def energy(k_link, k_tether, particle_tree, tree_particle_start, tree_template_particle_start,
           template_neighbors, template_pinned, particle_rest, pos, vel, dt: float = 0.0) -> float:
    """Kinetic + link potential k L^2 (d - 1 - ln d) (each link once) + tether potential, per unit
    mass. With dt > 0, semi-implicit Euler's shadow energy H + (dt/2) v.F(x) (v: the velocity
    that produced x), which the integrator conserves to O(dt^2) where H itself oscillates."""
    tree = np.asarray(particle_tree)
    P = len(tree)
    base = np.asarray(tree_particle_start)[tree]
    t = np.asarray(tree_template_particle_start)[tree] + np.arange(P) - base
    x = np.asarray(pos, np.float64)
    X = np.asarray(particle_rest, np.float32)
    nb = np.asarray(template_neighbors)[t]
    U = 0.0
    for k in range(26):
        has = np.flatnonzero(nb[:, k] >= 0)
        j = base[has] + nb[has, k]
        rest = np.linalg.norm(X[has] - X[j], axis=1).astype(np.float64)
        d = np.linalg.norm(x[has] - x[j], axis=1) / rest
        U += 0.5 * np.sum(k_link * rest ** 2 * (d - 1 - np.log(d)))  # each link seen from both ends
    U += 0.5 * k_tether * np.sum((x - np.asarray(particle_rest, np.float64)) ** 2)
    vel = np.asarray(vel, np.float64)
    shadow = 0.0
    if dt:
        zeros = np.zeros_like(x)
        force = lattice_integrate(dt, k_link, k_tether, 0.0, 0.0, 0.0, particle_tree, tree_particle_start,
                                  tree_template_particle_start, template_neighbors, template_pinned,
                                  particle_rest, zeros, None, None, None, None, zeros, x, zeros)[2]
        shadow = 0.5 * dt * float(np.sum(vel * force))
    return float(0.5 * np.sum(vel ** 2) + U + shadow)
