"""Shared by the stage tests: a small simulation and host views of its device buffers."""
import numpy as np

import clsway


def small_sim(fidelity="improved", device=None, **leaf_keys):
    scene = clsway.Scene(scene=clsway.SceneInfo(seed=4, fidelity=fidelity),
                         trees=[clsway.TreeSpec(preset="conifer")],
                         leaves=clsway.LeafSpec(**leaf_keys)).validate()
    return clsway.Simulation(scene, device=device)


def host(sim, buffer, n, width=3, dtype=np.float32):
    return sim.rt.to_host(buffer, (n, width) if width else (n,), dtype)
