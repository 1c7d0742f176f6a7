"""`clsway bench`: every simulation stage on the chosen device, side by side with the NumPy
reference backend running the same stages on the same state, with each stage's floor and the
fraction of it that the stage reaches: the bytes it must move at this device's memory bandwidth,
or, where larger, the flops it must do at this device's arithmetic peak (both measured in the
same run: a streaming copy kernel, and chains of float16 FMAs).

Bytes per step are a floor, derived from the field declarations: every array a launch binds,
counted once per launch and never for more rows than the launch has work-items. Flops per step
are declared by the stages whose kernels are arithmetic-bound (each module's ``flops``: the
lattice and the leaves), counted on their kernels. The NumPy side
restores the device's state into a NumPy-backend simulation, steps it with the very same stage
functions, and the device is stepped once from the same state: the largest difference of their
results is reported beside the timings (the two did the same work).
"""
from __future__ import annotations

import copy
import math
import statistics
import time
from pathlib import Path

import numpy as np

from .scene import Scene, load_scene
from .sim import Simulation
from .stages import lattice, leaves
from .stages.bench import bandwidth, fma_peak

COMPARED = {"particle_pos": "m", "particle_force_big": "m/s^2", "tip_pos": "m", "branch_vertex_pos": "m",
            "leaf_vertex_pos": "m"}


def load_or_default(path=None) -> Scene:
    """The scene at ``path``, else scenes/paper_forest.toml beside the package, else the defaults."""
    if path is not None:
        return load_scene(path)
    default = Path(__file__).resolve().parent.parent / "scenes" / "paper_forest.toml"
    return load_scene(default) if default.is_file() else Scene().validate()


def scene_with_trees(scene: Scene, trees: int) -> Scene:
    """The scene with ``trees`` trees at the same density (the area scales with the count)."""
    s = copy.deepcopy(scene)
    scale = math.sqrt(trees / max(scene.forest.count, 1))
    s.forest.count = trees
    s.forest.positions = ()
    s.forest.area = (max(scene.forest.area[0] * scale, 1.0), max(scene.forest.area[1] * scale, 1.0))
    s.time.preroll = 0.0
    s.time.wind_in = 0.0
    s.time.settle = 0.0  # the steps are timed, not the start (its cost is in the build's stats)
    return s.validate()


def stage_seconds(sim: Simulation, steps: int) -> tuple[dict[str, float], dict[str, int]]:
    """Seconds per step of each stage (waiting for the device between stages): the median over
    groups of ``noise_stride`` steps (the noise advances once a group) of the group's mean; and
    the floor of the bytes each stage moves a step, averaged likewise."""
    stride = sim.params.noise_stride
    groups = max(1, -(-steps // stride))
    sim.stage_bytes = {}
    runs: dict[str, list[float]] = {}
    substeps = sim.scene.time.substeps
    for _ in range(groups):
        sums: dict[str, float] = {}
        for _ in range(stride):
            sim.stage_seconds = {}
            sim.step()
            if sim.step_count % substeps == 0:
                sim.skin()  # once a frame, as a run skins (its share of a step is a third of it at 3 a frame)
            for k, v in sim.stage_seconds.items():
                sums[k] = sums.get(k, 0.0) + v
        for k, v in sums.items():
            runs.setdefault(k, []).append(v / stride)
    sim.stage_seconds = None
    moved = {k: int(v / (groups * stride)) for k, v in sim.stage_bytes.items()}
    return {k: statistics.median(v) for k, v in runs.items()}, moved


def stage_flops(sim: Simulation) -> dict[str, float]:
    """Floor of the flops of one step, per stage mark (only the arithmetic-bound stages declare them)."""
    return {**lattice.flops(sim.model, sim.params), **leaves.flops(sim.model, sim.params)}


def reference_comparison(sim: Simulation, steps: int = 3) -> tuple[dict[str, float], dict[str, float]]:
    """Median seconds per step of each stage on the NumPy backend, from the device's current
    state; and the largest difference (per compared field) between one NumPy step and one device
    step from that same state."""
    saved = sim.checkpoint()
    reference = Simulation(sim.scene, device="numpy")
    reference.restore(saved)
    reference.step()
    sim.restore(saved)
    sim.step()
    reference.skin()
    sim.skin()
    agreement = {name: float(np.abs(reference.state.host(name).astype(np.float64) - sim.state.host(name)).max(initial=0.0))
                 for name in COMPARED}
    seconds, _ = stage_seconds(reference, steps)
    return seconds, agreement


def run_steps(scene: Scene) -> int:
    """Steps of a default run of ``scene`` (its time.frames), its start-up's included: the wind-in
    and the settle before step 0 (improved fidelity), the preroll, then substeps a frame."""
    return scene.startup_steps + len(scene.frame_list) * scene.time.substeps


def run(scene: Scene, tree_counts: list[int], steps: int = 8, numpy: bool = True, device=None, log=None) -> dict:
    """The benchmark as one dict: device, bandwidth, then per tree count the stage table, and the
    floors' sum over a default run of the scene (run_steps) at that count."""
    results = {"bandwidth_gb_s": None, "cache_bandwidth_gb_s": None, "fma_peak_gflop_s": None, "counts": []}
    for i, count in enumerate(tree_counts):
        s = scene_with_trees(scene, count)
        t0 = time.perf_counter()
        sim = Simulation(s, device=device)
        build = time.perf_counter() - t0
        if results["bandwidth_gb_s"] is None:
            results["device"] = sim.backend.description
            results["bandwidth_gb_s"] = round(bandwidth(sim.backend), 2)
            # the same copy on a buffer that stays in cache: the fastest this device moves bytes at all
            results["cache_bandwidth_gb_s"] = round(bandwidth(sim.backend, megabytes=4, repeats=20), 2)
            results["fma_peak_gflop_s"] = round(fma_peak(sim.backend), 2)
        bw, peak = results["bandwidth_gb_s"] * 1e9, results["fma_peak_gflop_s"] * 1e9
        flops = stage_flops(sim)
        sim.step()  # programs built, caches warm
        dev, sizes = stage_seconds(sim, steps)
        entry = {"trees": count, "particles": sim.dims["particles"], "leaf_vertices": sim.dims["leaf_vertices"],
                 "build_s": round(build, 2)}
        ref = {}
        if numpy and i == 0:
            ref, agreement = reference_comparison(sim)
            entry["numpy_agreement"] = {k: float(f"{v:.3g}") for k, v in agreement.items()}
        rows = []
        total = sum(dev.values())
        for stage, seconds in dev.items():  # in the order Simulation.step marked them
            moved, work = sizes.get(stage, 0), flops.get(stage, 0.0)
            floor = max(moved / bw, work / peak)
            row = {"stage": stage, "ms_per_step": round(1000 * seconds, 3), "share_of_step": round(seconds / total, 3),
                   "bytes_per_step": moved, "flops_per_step": work,
                   "bandwidth_fraction": round(moved / seconds / bw, 3) if seconds > 0 else None,
                   "floor_ms": round(1000 * floor, 3), "floor_bound": "flops" if work / peak > moved / bw else "bytes",
                   "floor_fraction": round(floor / seconds, 3) if seconds > 0 else None}
            if stage in ref:
                row["numpy_ms_per_step"] = round(1000 * ref[stage], 3)
                row["speedup_vs_numpy"] = round(ref[stage] / seconds, 1) if seconds > 0 else None
            rows.append(row)
        floor_step, default_run = sum(r["floor_ms"] for r in rows) / 1000, run_steps(scene)
        entry.update({"ms_per_step": round(1000 * total, 2), "s_per_frame": round(total * s.time.substeps, 3),
                      "stages": rows, "device_memory_estimate_gb": round(sim.memory_estimate["total"] / 1e9, 3),
                      "run_steps": default_run, "run_floor_s": round(floor_step * default_run, 1),
                      "run_steps_s": round(total * default_run, 1)})
        results["counts"].append(entry)
        if log:
            log(entry)
        del sim
    return results


def format_table(results: dict) -> str:
    lines = [f"device: {results['device']}; streaming copy {results['bandwidth_gb_s']} GB/s (256 MB; "
             f"{results['cache_bandwidth_gb_s']} GB/s on 4 MB, in cache), multiply-add peak {results['fma_peak_gflop_s']} "
             "GFLOP/s, measured in this run"]
    for entry in results["counts"]:
        lines.append("")
        lines.append(f"{entry['trees']} trees: {entry['particles']:,} voxel particles, {entry['leaf_vertices']:,} leaf "
                     f"vertices; {entry['ms_per_step']} ms a step, {entry['s_per_frame']} s a frame; built in "
                     f"{entry['build_s']} s")
        if "run_floor_s" in entry:
            lines.append(f"a default run of the scene ({entry['run_steps']:,} steps, its start-up's included): the floors "
                         f"add up to {entry['run_floor_s']} s; its steps at these times {entry['run_steps_s']} s (the "
                         "start's relax, the frames' contacts and cache writes not counted)")
        if "numpy_agreement" in entry:
            lines.append("NumPy and device, one step from the same state, largest difference: " + ", ".join(
                f"{k} {v:.2g} {COMPARED[k]}" for k, v in entry["numpy_agreement"].items()))
        lines.append("| stage | ms/step | of step | MB/step | GFLOP/step | floor ms (bound) | of floor | NumPy ms/step | x NumPy |")
        lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in entry["stages"]:
            frac = f"{100 * r['floor_fraction']:.0f}%" if r["floor_fraction"] is not None else "-"
            npy = f"{r['numpy_ms_per_step']:.1f}" if "numpy_ms_per_step" in r else "-"
            ratio = f"{r['speedup_vs_numpy']:.1f}" if r.get("speedup_vs_numpy") else "-"
            gflop = f"{r['flops_per_step'] / 1e9:.2f}" if r["flops_per_step"] else "-"
            lines.append(f"| {r['stage']} | {r['ms_per_step']:.2f} | {100 * r['share_of_step']:.0f}% | "
                         f"{r['bytes_per_step'] / 1e6:.1f} | {gflop} | {r['floor_ms']:.2f} ({r['floor_bound']}) | {frac} | "
                         f"{npy} | {ratio} |")
    return "\n".join(lines)
