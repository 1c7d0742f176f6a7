"""Crowns against each other, frame by frame, in both fidelities: leaf vertices inside a branch
capsule and intersecting capsule pairs of different trees, on what each frame shows; the cost of
resolving them against the step; what resolving them does to the leaves (edge strain).

    python bench/contacts.py scenes/touching_crowns.toml [--frames 48] [--every 1] [--preroll S] [--json]

Contacts are counted by the NumPy reference of kernels/contacts.cl (clsway.measure.contacts), the
same rules in both modes; paper mode resolves none.
"""
import argparse
import json
import sys
import time

import numpy as np

import clsway
from clsway import measure


def run(scene_path, frames: int, fidelity: str, every: int = 1, preroll=None, device=None) -> dict:
    scene = clsway.load_scene(scene_path)
    scene.scene.fidelity = fidelity
    if preroll is not None:
        scene.time.preroll = preroll
    sim = clsway.Simulation(scene, device=device)
    sim.stage_seconds = {}
    edges = measure.triangle_edges(sim.topology)
    rows, started, timed = [], time.perf_counter(), 0
    for frame in sim.run(range(1, frames + 1, every)):
        if not rows:  # time the frames after the first: the first carries the start and the preroll
            sim.stage_seconds = {}
        else:
            timed += 1
        found = measure.contacts(sim, frame.leaf_positions)
        strain = measure.edge_strain(sim.topology, frame.leaf_positions, edges)
        rows.append({"frame": frame.index, **found, "strain_p99": float(np.percentile(strain, 99)),
                     "strain_max": float(strain.max()),
                     "moved_by_contacts_max_m": float(np.abs(frame.leaf_positions - sim.state.host("leaf_vertex_pos")).max())})
    seconds = time.perf_counter() - started
    stage = sim.stage_seconds
    contact_s = stage.pop("contacts", 0.0) / max(timed, 1)
    step_s = sum(stage.values()) / max(timed, 1)
    mean = lambda k: float(np.mean([r[k] for r in rows]))
    return {"scene": str(scene_path), "fidelity": fidelity, "frames": len(rows), "trees": sim.dims["trees"],
            "leaf_vertices_in_capsules_per_frame": mean("leaf_vertices_in_capsules"),
            "capsule_pairs_per_frame": mean("capsule_pairs"),
            "strain_p99_max": max(r["strain_p99"] for r in rows), "strain_max": max(r["strain_max"] for r in rows),
            "moved_by_contacts_max_m": max(r["moved_by_contacts_max_m"] for r in rows),
            "contacts_s_per_frame": round(contact_s, 4),
            "steps_s_per_frame": round(step_s, 4),
            "contacts_share_of_step": round(contact_s / step_s, 4) if step_s else 0.0,
            "wall_s": round(seconds, 1), "per_frame": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--every", type=int, default=1, help="measure every n-th frame (the run simulates them all)")
    ap.add_argument("--preroll", type=float, default=None, help="override time.preroll (s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    results = {mode: run(args.scene, args.frames, mode, args.every, args.preroll) for mode in ("paper", "improved")}
    if args.json:
        print(json.dumps(results, indent=1))
        return 0
    paper, improved = results["paper"], results["improved"]
    print(f"{args.scene}: {paper['trees']} trees, {improved['frames']} frames measured")
    print(f"{'':34}{'paper':>12}{'improved':>12}{'ratio':>8}")
    for key in ("leaf_vertices_in_capsules_per_frame", "capsule_pairs_per_frame"):
        ratio = improved[key] / paper[key] if paper[key] else float("nan")
        print(f"{key:34}{paper[key]:12.1f}{improved[key]:12.1f}{ratio:8.3f}")
    for key in ("strain_p99_max", "strain_max", "moved_by_contacts_max_m"):
        print(f"{key:34}{paper[key]:12.4f}{improved[key]:12.4f}")
    print(f"contacts: {improved['contacts_s_per_frame']:.3f} s a frame, {100 * improved['contacts_share_of_step']:.1f}% "
          f"of the frame's steps ({improved['steps_s_per_frame']:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
