"""Every kernel on a tiny tree, for Oclgrind's memory checker (`make oclgrind`, run by CI):

    oclgrind --log LOG python tests/oclgrind/smoke.py

A tiny OBJ tree (a trunk tube and a few leaves) keeps the interpreter fast; gusts and a wind
path are on, so every stage's kernels run (noise, gust noise, wind emit/advance, the collision
count/scan/scatter/gather, lattice, branches, leaves, forest placement). Exit 0 when the run
finished; Oclgrind itself reports invalid accesses in the log, which the Makefile checks.
"""
import sys
import tempfile
from pathlib import Path

import numpy as np


def tiny_obj(path: Path) -> None:
    lines, faces = [], []
    ring = 6
    for level in range(5):  # a tube 2 m tall, 8 cm across
        y = 0.5 * level
        for k in range(ring):
            a = 2 * np.pi * k / ring
            lines.append(f"v {0.04 * np.cos(a):.4f} {y:.4f} {0.04 * np.sin(a):.4f}")
    lines.append("usemtl bark")
    for level in range(4):
        for k in range(ring):
            a, b = level * ring + k + 1, level * ring + (k + 1) % ring + 1
            lines.append(f"f {a} {b} {b + ring} {a + ring}")
    base = len([x for x in lines if x.startswith("v ")])
    lines.append("usemtl leaf")
    for n, (x, y, z) in enumerate([(0.05, 1.8, 0.0), (-0.05, 1.5, 0.05), (0.0, 1.2, -0.06)]):
        first = base + n * 6 + 1
        for j in range(3):  # a 2x3 vertex leaf, 12 cm long
            for i in range(2):
                lines.insert(base + n * 6 + j * 2 + i, f"v {x + 0.04 * i:.4f} {y + 0.06 * j:.4f} {z:.4f}")
        for j in range(2):
            a = first + 2 * j
            faces.append(f"f {a} {a + 1} {a + 3} {a + 2}")
    lines += faces
    path.write_text("\n".join(lines) + "\n")


def main() -> int:
    import clsway
    from clsway.scene import WindSpec, WindStageSpec
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "tiny.obj"
        tiny_obj(obj)
        scene = clsway.Scene(
            scene=clsway.SceneInfo(seed=1), time=clsway.TimeSpec(substeps=3, preroll=0.0, settle=0.0, wind_in=0.0, frames="1-2"),
            trees=[clsway.TreeSpec(obj=str(obj))], forest=clsway.ForestSpec(count=2, positions=[(0, 0), (1.5, 0)]),
            lattice=clsway.LatticeSpec(voxel_size=0.2), noise=clsway.NoiseSpec(gust_amplitude=1.0, gust_size=0.5),
            wind=[WindSpec(points=[(-3, 1.5, 0), (3, 1.5, 0)], radius=0.2, coupling=0.5,
                           stages=[WindStageSpec(births=6, lifetime=1.0), WindStageSpec(births=2, split_age=0.05, lifetime=0.2)])],
        ).validate()
        sim = clsway.Simulation(scene)
        for frame in sim.run([1, 2]):
            assert np.isfinite(frame.leaf_positions).all()
        print(f"oclgrind smoke: {sim.dims['particles']} particles, {sim.dims['leaf_vertices']} leaf vertices, "
              f"{len(frame.wind_positions)} wind particles, {frame.stats['wind_hit_particles']} hit; on {sim.backend.description}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
