"""Dask (clsway/cluster.py) on a LocalCluster of worker processes: tiles as tasks give the
single-process cache bit for bit, a worker killed with kill -9 in the middle of its tile loses
nothing, render chunks write the EXRs one process does, and a scheduler that cannot be reached
is one clear error."""
import json
import os
import signal
import time

import numpy as np
import pytest

import clsway
from clsway import cluster
from clsway.cache import tile_dir
from clsway.tiles import TileSpec
from test_resume import SCENE as RESUME_SCENE

# test_resume's one conifer, a second beside it (two tiles), the wind along both, 48 frames
SCENE = (RESUME_SCENE.replace('frames = "1-40"', 'frames = "1-48"')
         .replace('preset = "conifer"\n', 'preset = "conifer"\n[forest]\ncount = 2\npositions = [[0, 0], [6, 0]]\n')
         .replace("[[-12, 5, 0], [12, 5, 0]]", "[[-12, 5, 0], [18, 5, 0]]")
         + '[render]\nresolution = [48, 27]\nspp = 2\naovs = ["Z"]\n')


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    path = tmp_path_factory.mktemp("dask") / "dask.toml"
    path.write_text(SCENE)
    return clsway.load_scene(path)


@pytest.fixture(scope="module")
def whole(scene, tmp_path_factory):
    return clsway.simulate(scene, tmp_path_factory.mktemp("whole") / "c", progress=False, checkpoint_minutes=0)


@pytest.fixture(scope="module")
def client():
    with cluster.connect("local:2", quiet=True) as c:
        yield c


def _same_frames(a: clsway.Cache, b: clsway.Cache) -> None:
    assert a.frames == b.frames
    for f in a.frames:
        for name in ("leaf_positions", "branch_positions", "particle_wind_force"):
            np.testing.assert_array_equal(getattr(a.frame(f), name), getattr(b.frame(f), name), err_msg=f"{f} {name}")


def _tile_frames(out, tile: TileSpec) -> list[int]:
    try:
        return json.loads((tile_dir(out, tile) / "manifest.json").read_text())["frames"]
    except (OSError, ValueError, KeyError):
        return []


def test_a_worker_killed_mid_tile_loses_nothing(scene, whole, client, tmp_path):
    """Two tiles on two workers, checkpoints every 4 frames; the worker running tile 1 is killed
    (SIGKILL, its process gone) after 8 or more of its 48 frames: the scheduler runs the task
    again, it resumes from the tile's checkpoint, and the cache equals the undisturbed
    single-process run's, bit for bit."""
    out = tmp_path / "c"
    futures = cluster.submit_simulation(client, scene, out, tiles=2, checkpoint_every=4, checkpoint_minutes=0)
    first = TileSpec(1, 2)
    deadline = time.time() + 300
    while len(_tile_frames(out, first)) < 8 and time.time() < deadline:
        time.sleep(0.05)
    pids = client.run(os.getpid)
    key = futures[0].key
    running = [w for w, keys in client.processing().items() if key in keys]
    assert running, "tile 1 is not running on any worker"
    done_before = len(_tile_frames(out, first))
    assert 8 <= done_before < 48, f"the kill landed outside the tile ({done_before} frames)"
    os.kill(pids[running[0]], signal.SIGKILL)
    results = cluster.gather(client, futures)
    assert [r.frames for r in results] == [list(range(1, 49))] * 2
    manifest = json.loads((tile_dir(out, first) / "manifest.json").read_text())
    assert manifest["resumed_from"] and manifest["resumed_from"][0] % 4 == 0  # from a checkpoint, not from scratch
    _same_frames(whole, clsway.open_cache(out))


def test_render_chunks_on_workers_write_the_exrs_one_process_writes(scene, whole, client, tmp_path):
    """Frames 1-4 in chunks of 2 on the workers; frames 1 and 4 again in this process: same pixels."""
    from clsway.render import render_sequence
    from clsway.render.exr import read_exr
    results = cluster.render_on_cluster(client, scene, whole.dir, str(tmp_path / "d.####.exr"), frames=[1, 2, 3, 4],
                                        chunk=2, progress=False)
    assert sorted(r.name for r in results) == ["render 1-2", "render 3-4"]
    render_sequence(scene, whole.dir, str(tmp_path / "l.####.exr"), frames=[1, 4], progress=False, log=lambda line: None)
    for f in (1, 4):
        got, _ = read_exr(tmp_path / f"d.{f:04d}.exr")
        want, _ = read_exr(tmp_path / f"l.{f:04d}.exr")
        for channel in want:
            np.testing.assert_array_equal(got[channel], want[channel], err_msg=f"{f} {channel}")


def test_an_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(cluster.ClusterError, match=r"cannot reach the Dask scheduler.*check that it runs"):
        with cluster.connect("tcp://127.0.0.1:9", quiet=True, timeout="1s"):
            pass
    with pytest.raises(clsway.errors.InputError, match="no such scheduler file"):
        with cluster.connect("no/such/scheduler.json", quiet=True):
            pass


def test_chunks_are_contiguous_and_cover_the_frames():
    assert cluster.chunks([1, 2, 3, 4, 5], 2) == [[1, 2], [3, 4], [5]]
    with pytest.raises(clsway.errors.InputError, match="--chunk"):
        cluster.chunks([1], 0)


def test_a_run_that_goes_bad_fails_once_not_after_retries(tmp_path, client):
    """A SimulationError is the same bits wherever it runs: the task returns it (Dask sees a
    finished task, so its retries are not spent rerunning a doomed tile) and gather raises it."""
    path = tmp_path / "bad.toml"
    path.write_text(SCENE.replace("gust_amplitude = 1.0", "gust_amplitude = 1.0\namplitude = 1e9"))
    bad = clsway.load_scene(path)
    futures = cluster.submit_simulation(client, bad, tmp_path / "c", tiles=2, frames=[1])
    done = [f.result() for f in futures]  # no exception: the tasks finished, returning their failure
    assert all(f.status == "finished" for f in futures)
    assert all(isinstance(r, cluster.TaskFailure) and isinstance(r.error, clsway.errors.SimulationError) for r in done)
    with pytest.raises(clsway.errors.SimulationError, match=r"frame 1: stage 'lattice'"):
        cluster.gather(client, futures)
