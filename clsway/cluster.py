"""Scale-out on Dask distributed: a forest's tiles (clsway.tiles) as simulation tasks, frame
ranges as render tasks, on any Dask cluster, from a laptop's ``LocalCluster`` to SLURM or
Kubernetes (docs/method.md, "Tiles"; README, "Farms and clusters").

A task is one call of the same library function a single machine runs (``jobs.simulate`` with
``tile=K/N``; ``render_sequence`` over a contiguous chunk of frames), writing into a cache and an
EXR folder that every worker sees. Tasks resume: a worker killed mid-tile loses nothing, because
the scheduler runs the task again (``distributed.scheduler.allowed-failures``, for dead workers;
``retries``, for exceptions) and the rerun continues from the tile's newest checkpoint, giving
the same bytes. Workers run one task at a time (``threads_per_worker=1``): the OpenCL CPU device
has the cores, its thread count set per worker.
"""
from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .errors import ClswayError, DeviceError, InputError, SimulationError
from .frames import Progress, as_frame_list
from .tiles import TileSpec

RETRIES = 2            # reruns of a task that raised (a worker's death is counted by the scheduler)
# Errors that a rerun would only repeat (bad input; a run that went bad, bit for bit the same
# wherever it runs): a task returns them instead of raising, so that Dask does not retry them.
# A DeviceError is retried: another worker's device may have what this one lacks.
NOT_RETRIED = (InputError, SimulationError)
CONNECT_TIMEOUT = "15s"


class ClusterError(ClswayError):
    """A Dask scheduler that cannot be reached, or a cluster that cannot run the job."""


@dataclass
class TaskResult:
    """What one task reports back: where it ran and what it cost."""
    name: str
    worker: str
    device: str
    frames: list[int]
    seconds: float
    peak_rss_bytes: int


@dataclass
class TaskFailure:
    """A task's error of a kind in NOT_RETRIED, returned to :func:`gather`, which raises it."""
    error: ClswayError


def worker_env(threads: int) -> dict[str, str]:
    """Environment of a LocalCluster's worker process: its OpenCL CPU device on ``threads``
    threads (PoCL 3.0 reads POCL_MAX_PTHREAD_COUNT, later releases POCL_CPU_MAX_CU_NUM), and so
    its NumPy's."""
    threads = str(max(1, int(threads)))
    return {"POCL_MAX_PTHREAD_COUNT": threads, "POCL_CPU_MAX_CU_NUM": threads, "OMP_NUM_THREADS": threads}


@contextmanager
def connect(address: str, quiet: bool = False, timeout: str = CONNECT_TIMEOUT):
    """A ``distributed.Client`` for ``address``: ``local`` or ``local:N`` (a LocalCluster of N
    worker processes on this machine, default one per two cores), ``tcp://HOST:PORT`` (a running
    scheduler), or the path of a scheduler file (``dask scheduler --scheduler-file``). Prints the
    dashboard's address. Raises ClusterError with what to check when it cannot connect."""
    import dask
    from distributed import Client, LocalCluster

    cluster = None
    text = str(address).strip()
    # no pre-spawn environment: Dask's nannies set MALLOC_TRIM_THRESHOLD_=65536 there, which made
    # NumPy-heavy tasks 2x slower (glibc's default trimming is left alone)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": {}}):
        try:
            if text == "local" or text.startswith("local:"):
                count = text.partition(":")[2]
                try:
                    workers = int(count) if count else max(1, (os.cpu_count() or 2) // 2)
                except ValueError:
                    raise InputError(f"--dask {text}: expected local or local:N (N workers), got {text!r}") from None
                if workers < 1:
                    raise InputError(f"--dask {text}: at least one worker")
                threads = max(1, (os.cpu_count() or 1) // workers)
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", env=worker_env(threads))
                client = Client(cluster, timeout=timeout)
            elif "://" in text or (":" in text and not Path(text).exists()):
                client = Client(text, timeout=timeout)
            else:
                if not Path(text).is_file():
                    raise InputError(f"--dask {text}: no such scheduler file (expected local[:N], tcp://HOST:PORT "
                                     "or the path of a scheduler file)")
                client = Client(scheduler_file=text, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            if cluster is not None:
                cluster.close()
            raise ClusterError(f"--dask {text}: cannot reach the Dask scheduler ({exc}); check that it runs, "
                               "its address and port, and any firewall between") from None
    if not quiet:
        print(f"dask: {worker_count(client)} workers, dashboard {client.dashboard_link}", file=sys.stderr, flush=True)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_count(client) -> int:
    return len(client.scheduler_info().get("workers", {}))


def _peak_rss() -> int:
    import resource
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return "local"


def simulate_tile(scene, out_dir: str, tile: str, frames: list[int], device, voxels: bool,
                  checkpoint_every: int, checkpoint_minutes: float) -> TaskResult:
    """One simulation task: ``jobs.simulate`` of one tile, resuming from its checkpoint."""
    from .jobs import simulate
    started = time.perf_counter()
    try:
        cache = simulate(scene, out_dir, frames=frames, device=device, voxels=voxels, progress=False,
                         checkpoint_every=checkpoint_every, checkpoint_minutes=checkpoint_minutes, tile=tile)
    except NOT_RETRIED as exc:
        return TaskFailure(exc)
    manifest = cache.tile_manifests[TileSpec.parse(tile).index - 1]
    return TaskResult(f"simulate tile {tile}", _worker_name(), manifest.get("device", ""),
                      list(manifest["frames"]), round(time.perf_counter() - started, 3), _peak_rss())


def render_chunk(scene, cache_dir: str, output: str, frames: list[int], options: dict) -> TaskResult:
    """One render task: a contiguous chunk of frames, skipping those already complete."""
    from .render import render_sequence
    started = time.perf_counter()
    try:
        stats = render_sequence(scene, cache_dir, output, frames=frames, progress=False, skip_existing=True,
                                log=lambda line: None, **options)
    except NOT_RETRIED as exc:
        return TaskFailure(exc)
    return TaskResult(f"render {frames[0]}-{frames[-1]}", _worker_name(), "", list(stats.frames),
                      round(time.perf_counter() - started, 3), _peak_rss())


def chunks(frames: list[int], size: int) -> list[list[int]]:
    """``frames`` (ascending) in contiguous runs of at most ``size``."""
    if size < 1:
        raise InputError(f"--chunk: must be at least 1, got {size}")
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def gather(client, futures: list, label: str = "tasks", progress: bool = False) -> list[TaskResult]:
    """Wait for every task, a progress line per task done; the first failure (after its retries;
    a :class:`TaskFailure` has none) cancels the rest and is raised as it was (a ClswayError keeps
    its exit code)."""
    from distributed import as_completed
    bar = Progress(len(futures), label=label, enabled=progress, unit="task")
    results = []
    try:
        for future in as_completed(futures):
            if future.status == "error":
                exc = future.exception()
                client.cancel(futures)
                if isinstance(exc, ClswayError):
                    raise exc
                raise ClusterError(f"{label}: a task failed on the cluster: {type(exc).__name__}: {exc}") from exc
            result = future.result()
            if isinstance(result, TaskFailure):
                client.cancel(futures)
                raise result.error
            results.append(result)
            bar.update()
    finally:
        bar.close()
    return sorted(results, key=lambda r: r.name)


def submit_simulation(client, scene, out_dir, tiles: int | None = None, frames=None, device=None,
                      voxels: bool = False, checkpoint_every: int = 0, checkpoint_minutes: float = 10.0,
                      gpu: bool = False) -> list:
    """Submit ``scene``'s simulation into ``out_dir`` as ``tiles`` tile tasks (default: one per
    worker, at most one per tree), each over the whole frame range; returns their futures, keyed
    ``clsway-simulate-<scene hash>-K-of-N``. ``gpu``: only on workers started with
    ``--resources GPU=1``."""
    from .scene import Scene, load_scene
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    count = min(int(tiles or max(1, worker_count(client))), scene.forest.count)
    frame_list = as_frame_list(frames, scene.frame_list)
    out = str(Path(out_dir).resolve())
    return [client.submit(simulate_tile, scene, out, f"{k}/{count}", frame_list, device, voxels, checkpoint_every,
                          checkpoint_minutes, key=f"clsway-simulate-{scene.hash()}-{k}-of-{count}", retries=RETRIES,
                          pure=False, resources={"GPU": 1} if gpu else None)
            for k in range(1, count + 1)]


def simulate_on_cluster(client, scene, out_dir, progress: bool = True, **options) -> list[TaskResult]:
    """:func:`submit_simulation`, then wait for every tile (see :func:`gather`)."""
    futures = submit_simulation(client, scene, out_dir, **options)
    return gather(client, futures, f"tiles of {len(futures)}", progress)


def render_on_cluster(client, scene, cache_dir, output: str, frames=None, chunk: int | None = None,
                      progress: bool = True, **options) -> list[TaskResult]:
    """Render the cache's ``frames`` (default: all) as tasks of ``chunk`` contiguous frames
    (default: the frames split evenly over twice the workers)."""
    from .cache import open_cache
    from .render.sequence import frames_to_render
    from .scene import Scene, load_scene
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    frame_list = sorted(frames_to_render(open_cache(cache_dir), frames))  # refuses frames not in the cache
    size = chunk or max(1, -(-len(frame_list) // (2 * max(1, worker_count(client)))))
    cache, out = str(Path(cache_dir).resolve()), str(Path(output).resolve())
    futures = [client.submit(render_chunk, scene, cache, out, part, options, retries=RETRIES, pure=False,
                             key=f"clsway-render-{scene.hash(render=True)}-{part[0]}-{part[-1]}")
               for part in chunks(frame_list, size)]
    return gather(client, futures, "render chunks", progress)


def require_device_on_workers(client, device=None) -> None:
    """Every worker has the OpenCL device (the first check a job makes: one clear message instead
    of a task failing on each worker in turn)."""
    def probe(device):
        from .runtime import get_backend
        return get_backend(device).description
    try:
        client.run(probe, device)
    except DeviceError as exc:
        raise DeviceError(f"a Dask worker has no usable OpenCL device: {exc}") from None
