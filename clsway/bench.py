"""`clsway bench`: every simulation stage on the chosen device, side by side with its NumPy
reference, with the bytes it must move and the fraction of this device's memory bandwidth that
reaches (the bandwidth is measured in the same run, by a streaming copy kernel).

Bytes per step are a floor: every array a stage reads or writes, counted once per launch (what
a perfect cache would move). The NumPy reference runs the same stage once on the same state; on
big scenes it runs on a sample of the elements and is scaled to all of them (said in its row).
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import ops
from .reference import branches as ref_branches
from .reference import collide as ref_collide
from .reference import lattice as ref_lattice
from .reference import leaves as ref_leaves
from .reference import noise as ref_noise
from .reference import wind as ref_wind
from .scene import Scene
from .sim import Simulation


def bandwidth(rt, megabytes: int = 256, repeats: int = 5) -> float:
    """Device memory bandwidth (GB/s: bytes read + written per second) of a streaming copy."""
    n = megabytes * 2**20 // 16
    src, dst = rt.zeros(n * 16), rt.empty(n * 16)
    ops.bench_copy(rt, n, src, dst)
    rt.queue.finish()
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        ops.bench_copy(rt, n, src, dst)
        rt.queue.finish()
        best = min(best, time.perf_counter() - t)
    return 2 * n * 16 / best / 1e9


def stage_bytes(sim: Simulation) -> dict[str, int]:
    """Floor of the bytes each stage moves in one step (each array touched once per launch)."""
    P, N, L, B, V = sim.particle_count, sim.leaf_vertex_count, sim.leaves.count, sim.bones.count, sim.branch_vertex_count
    Pt = sum(la.particle_count for la in sim.lattices)
    K = sim.noise.filter.sections
    E = len(sim.model["spring_other"])
    out = {
        "noise_advance": P * (2 * 12 * (K + 1) + 8 + 12) + (sim.gust.count * (2 * 12 * (K + 1) + 20) if sim.gust else 0),
        "lattice_integrate": P * (5 * 12 + 4 + 36) + Pt * (26 * 4 + 1),
        "branches_drive": B * (4 * 12 + 2 * 12 + 3 * 12),
        "branches_solve": B * (12 * 6 + 16 + 48),
        "branches_skin": V * (12 + 16 + 16 + 12) + B * 48,
        "leaves_drive": L * (4 + 12) + N * (4 + 4 + 12),
        "leaves_integrate": sim.leaf_substeps * (N * (3 * 12 + 24 + 4 + 1 + 4) + E * 8 + B * 96),
    }
    if sim.wind is not None:
        S, C = sim.wind.plan.slot_count, sim.wind.plan.cell_count
        out["wind_emit_advance"] = S * (4 + 12 + 12 + 4 + 4 + 4 + 12 + 4 + 12 + 4)
        out["collide_bin"] = S * (4 + 12 + 4 + 4 + 4 + 4) + C * (4 * 4)
        out["collide_gather"] = P * (12 + 12 + 4 + 12) + S * 24 + C * 4
    return out


def stage_items(sim: Simulation) -> dict[str, int]:
    P, N = sim.particle_count, sim.leaf_vertex_count
    out = {"noise_advance": P, "lattice_integrate": P, "branches_drive": sim.bones.count, "branches_solve": sim.bones.count,
           "branches_skin": sim.branch_vertex_count, "leaves_drive": sim.leaves.count,
           "leaves_integrate": N * sim.leaf_substeps}
    if sim.wind is not None:
        out.update(wind_emit_advance=sim.wind.plan.slot_count, collide_bin=sim.wind.plan.slot_count, collide_gather=P)
    return out


def device_stage_seconds(sim: Simulation, steps: int) -> dict[str, float]:
    """Seconds per step of each stage, waiting for the device between stages."""
    sim.step()  # programs built, caches warm
    sim.stage_seconds = {}
    for _ in range(steps):
        sim.step()
    times = {k: v / steps for k, v in sim.stage_seconds.items()}
    sim.stage_seconds = None
    return times


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def reference_stage_seconds(sim: Simulation, sample: int = 4000) -> dict[str, tuple[float, str]]:
    """Seconds the NumPy reference takes for one step of each stage on the simulation's current
    state, and a note when it ran on a sample of the elements and was scaled."""
    rt, m, s = sim.rt, sim.model, sim.scene
    h = lambda buf, n, w=3, dt=np.float32: rt.to_host(buf, (n, w) if w else (n,), dt)
    P, B, N, V = sim.particle_count, sim.bones.count, sim.leaf_vertex_count, sim.branch_vertex_count
    dt, paper = s.dt, sim.paper
    out: dict[str, tuple[float, str]] = {}
    def noise_reference(bank, stream_base):  # what one NoiseBank.advance does
        K = bank.filter.sections
        state = h(bank.d_state, bank.count * 3 * (K + 1), 0).reshape(bank.count, 3, K + 1)
        key, tree = h(bank.d_key, bank.count, 0, np.uint32), h(bank.d_tree, bank.count, 0, np.int32)
        f = bank.filter
        return _timed(lambda: ref_noise.noise_advance(bank.seed, stream_base, sim.step_count, f.gain, key, tree,
                                                      f.zero, f.pole, state))
    out["noise_advance"] = (noise_reference(sim.noise, 0) + (noise_reference(sim.gust, 2) if sim.gust else 0.0), "")
    pos, vel, rest = h(sim.particle_pos[0], P), h(sim.particle_vel[0], P), h(sim.particle_rest, P)
    noise, force_big = h(sim.noise.d_value, P), h(sim.force_big, P)
    gust = h(sim.gust.d_value, sim.gust.count) if sim.gust else None
    out["lattice_integrate"] = (_timed(lambda: ref_lattice.lattice_integrate(
        dt, s.lattice.k_link, 0.0 if paper else s.lattice.k_tether, s.lattice.damping, s.noise.amplitude,
        s.noise.gust_amplitude, m["particles.tree"], m["particles.start"], m["particles.template_start"],
        m["neighbors"], m["pinned"], rest, noise, m["gusts.start"], m["gust_node"], m["gust_weight"], gust, force_big,
        pos, vel)), "")
    accel = h(sim.particle_accel, P)
    tail0, head0 = h(sim.bone_rest_tail, B), h(sim.bone_rest_head, B)
    tips, tip_vel = h(sim.tip_pos, B), h(sim.tip_vel, B)
    r_min = 0.0 if paper else s.leaves.r_min
    target, home = np.zeros((B, 3), np.float32), np.zeros((B, 3), np.float32)
    out["branches_drive"] = (_timed(lambda: ref_branches.branches_drive(
        dt, r_min, s.bones.damping, m["bones.tree"], m["bones.start"], m["bones.template_start"], m["particles.start"],
        m["tree_scale"], m["tree_h"], m["tip_particle"], m["tip_R"], accel, pos, rest, tail0, tips.copy(),
        tip_vel.copy(), target, home)), "")
    heads = h(sim.bone_head, B).astype(np.float64)
    mats = h(sim.bone_matrix[1], B, 12).astype(np.float64)
    out["branches_solve"] = (_timed(lambda: ref_branches.branches_solve(
        dt, 0.0 if paper else s.bones.return_rate, 0 if paper else 1, m["bones.start"], m["bones.template_start"],
        m["bone_parent"], head0, tail0, home.astype(np.float64), target.astype(np.float64), np.zeros((B, 4)),
        tips.astype(np.float64), tip_vel.astype(np.float64), heads, mats)), "")
    brest = h(sim.branch_rest, V)
    out["branches_skin"] = (_timed(lambda: ref_branches.branches_skin(
        m["branch_vertices.tree"], m["branch_vertices.start"], m["branch_vertices.template_start"], m["bones.start"],
        m["skin_bones"], m["skin_weights"], mats.astype(np.float32), brest)), "")
    result = {}
    out["leaves_drive"] = (_timed(lambda: result.update(drive=ref_leaves.leaves_drive(
        r_min, m["leaves.tree"], m["leaves.start"], m["leaves.template_start"], m["leaf_vertex_start"],
        m["leaf_vertices.start"], m["leaf_vertices.template_start"], m["vertex_particle"], m["vertex_R"],
        m["particles.start"], m["tree_scale"], m["tree_h"], accel))), "")
    driver, drive = result["drive"]
    lv = s.leaves
    lpos, lvel, lrest = h(sim.leaf_pos[0], N), h(sim.leaf_vel[0], N), h(sim.leaf_rest, N)
    m0 = h(sim.bone_matrix[0], B, 12)
    one = _timed(lambda: ref_leaves.leaves_integrate(
        dt / sim.leaf_substeps, 1.0, dt, lv.stiffness, lv.k_petiole, lv.k_tip, lv.damping, lv.d_petiole, lv.d_tip,
        0.0 if paper else lv.tie, m["leaf_vertices.tree"], m["leaf_vertices.start"], m["leaf_vertices.template_start"],
        m["leaves.start"], m["leaves.template_start"], m["bones.start"], m["vertex_leaf"], m["vertex_petiole"],
        m["leaf_bone"], m["spring_start"], m["spring_other"], m["spring_weight"], m0, mats.astype(np.float32), lrest,
        driver, drive, lpos, lvel))
    out["leaves_integrate"] = (one * sim.leaf_substeps, "")
    if sim.wind is not None:
        w = sim.wind
        hw = w.state()
        S = w.plan.slot_count
        wm = w.model
        count = min(S, sample)
        t = _timed(lambda: ref_wind.wind_advance(count, sim.step_count + w.plan.warmup_steps, dt, wm["segment_wind"],
                                                 wm["segment_decay"], wm["segment_life"], wm["segment_follow"],
                                                 wm["slot_segment"],
                                                 wm["path_start"], wm["path_spacing"], wm["path_tangent"],
                                                 hw["birth"][:count], hw["pos"][:count], hw["dir"][:count],
                                                 hw["speed0"][:count], hw["arc"][:count]))
        # births and splits: every launch of the next frame's steps, on the host state, per step
        step0 = sim.step_count + w.plan.warmup_steps
        buffers = [wm[k] for k in ("segment_wind", "segment_stage", "segment_decay", "segment_follow", "path_start",
                                   "path_spacing", "path_pos", "path_tangent")]
        state = [hw[k] for k in ("birth", "pos", "dir", "speed0", "arc", "unborn")]
        emit = sum(_timed(lambda: ref_wind.wind_emit(*args, *buffers, *state))
                   for step in range(step0, step0 + s.time.substeps) for args in w.emit_batches(step))
        out["wind_emit_advance"] = (t * S / count + emit / s.time.substeps,
                                    f"advance of {count:,} slots scaled to {S:,}, plus one frame's births per step")
        C = w.plan.cell_count
        def bin_reference():  # the four binning stages, in the order the step runs them
            cell, count, _ = ref_collide.collide_count(S, wm["slot_wind"], wm["space_lo"], wm["space_inv_edge"],
                                                       wm["space_dims"], wm["space_cell_start"], wm["space_block_dims"],
                                                       wm["space_block_start"], hw["birth"], hw["pos"], C, w.block_count)
            block_sum = ref_collide.collide_scan_blocks(w.blocks, C, w.block_size, count)
            start = ref_collide.collide_scan_cells(w.blocks, C, w.block_size, count, block_sum)
            ref_collide.collide_scatter(S, cell, start, count)
        out["collide_bin"] = (_timed(bin_reference), "")
        rows = min(P, 200)
        pick = np.random.default_rng(0).choice(P, rows, replace=False)
        t = _timed(lambda: ref_collide.collide_gather(rows, len(w.specs), wm["space_lo"], wm["space_inv_edge"],
                                                      wm["space_dims"], wm["space_cell_start"], wm["radius"],
                                                      wm["coupling"], wm["slot_wind"], hw["birth"], hw["pos"],
                                                      hw["vel"], m["particles.tree"][pick], m["tree_h"], pos[pick],
                                                      vel[pick]))
        out["collide_gather"] = (t * P / rows, f"brute force on {rows} particles x {S:,} wind particles, scaled to {P:,}")
    return out


def scene_with_trees(scene: Scene, trees: int) -> Scene:
    """The scene with ``trees`` trees at the same density (the area scales with the count)."""
    import copy
    s = copy.deepcopy(scene)
    scale = math.sqrt(trees / max(scene.forest.count, 1))
    s.forest.count = trees
    s.forest.positions = ()
    s.forest.area = (max(scene.forest.area[0] * scale, 1.0), max(scene.forest.area[1] * scale, 1.0))
    s.time.preroll = 0.0
    return s.validate()


def run(scene: Scene, tree_counts: list[int], steps: int = 8, numpy: bool = True, device=None, log=None) -> dict:
    """The benchmark as one dict: device, bandwidth, then per tree count the stage table."""
    results = {"bandwidth_gb_s": None, "counts": []}
    for i, count in enumerate(tree_counts):
        s = scene_with_trees(scene, count)
        t0 = time.perf_counter()
        sim = Simulation(s, device=device)
        build = time.perf_counter() - t0
        if results["bandwidth_gb_s"] is None:
            results["device"] = sim.rt.description
            results["bandwidth_gb_s"] = round(bandwidth(sim.rt), 2)
        bw = results["bandwidth_gb_s"] * 1e9
        dev = device_stage_seconds(sim, steps)
        ref = reference_stage_seconds(sim) if numpy and i == 0 else {}
        sizes, items = stage_bytes(sim), stage_items(sim)
        rows = []
        for stage, seconds in dev.items():  # in the order Simulation.step marked them
            row = {"stage": stage, "ms_per_step": round(1000 * seconds, 3), "items": items.get(stage, 0),
                   "items_per_s": round(items.get(stage, 0) / seconds) if seconds > 0 else None,
                   "bytes_per_step": sizes.get(stage, 0),
                   "bandwidth_fraction": round(sizes.get(stage, 0) / seconds / bw, 3) if seconds > 0 else None}
            if stage in ref:
                row["numpy_ms_per_step"] = round(1000 * ref[stage][0], 3)
                row["speedup_vs_numpy"] = round(ref[stage][0] / seconds, 1) if seconds > 0 else None
                if ref[stage][1]:
                    row["numpy_note"] = ref[stage][1]
            rows.append(row)
        total = sum(dev.values())
        entry = {"trees": count, "particles": sim.particle_count, "leaf_vertices": sim.leaf_vertex_count,
                 "build_s": round(build, 2), "ms_per_step": round(1000 * total, 2),
                 "s_per_frame": round(total * s.time.substeps, 3), "stages": rows,
                 "device_memory_estimate_gb": round(sim.memory_estimate["total"] / 1e9, 3)}
        results["counts"].append(entry)
        if log:
            log(entry)
        del sim
    return results


def format_table(results: dict) -> str:
    lines = [f"device: {results['device']}; streaming copy {results['bandwidth_gb_s']} GB/s (measured in this run)"]
    for entry in results["counts"]:
        lines.append("")
        lines.append(f"{entry['trees']} trees: {entry['particles']:,} voxel particles, {entry['leaf_vertices']:,} leaf "
                     f"vertices; {entry['ms_per_step']} ms a step, {entry['s_per_frame']} s a frame; built in "
                     f"{entry['build_s']} s")
        lines.append("| stage | ms/step | items/s | MB/step | of bandwidth | NumPy ms/step | x NumPy |")
        lines.append("| --- | --- | --- | --- | --- | --- | --- |")
        for r in entry["stages"]:
            ips = f"{r['items_per_s']:.3g}" if r["items_per_s"] else "-"
            frac = f"{100 * r['bandwidth_fraction']:.0f}%" if r["bandwidth_fraction"] is not None else "-"
            npy = f"{r['numpy_ms_per_step']:.1f}" if "numpy_ms_per_step" in r else "-"
            ratio = f"{r['speedup_vs_numpy']:.1f}" if r.get("speedup_vs_numpy") else "-"
            lines.append(f"| {r['stage']} | {r['ms_per_step']:.2f} | {ips} | {r['bytes_per_step'] / 1e6:.1f} | {frac} | "
                         f"{npy} | {ratio} |")
    return "\n".join(lines)
