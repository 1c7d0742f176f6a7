"""The ``clsway`` command: parse the arguments, call the library, map its errors to exit codes.

Exit codes: 0 done; 1 runtime failure (device, cache, I/O, the watchdog); 2 bad input (scene,
frame range, option). Only clsway's own errors (:mod:`clsway.errors`) become exit codes; any
other exception is a bug and keeps its traceback.
"""
from __future__ import annotations

import functools
import json
import sys

import click

from . import __version__
from .errors import ClswayError, FrameRangeError, InputError
from .frames import parse_frames, with_neighbours


def _exits(command):
    """Run a command; a ClswayError becomes its message on stderr and its exit code."""
    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except ClswayError as exc:
            click.echo(f"clsway: error: {exc}", err=True)
            sys.exit(exc.exit_code)
    return wrapper


def _frames(ctx, param, value):
    if value is None:
        return None
    try:
        return parse_frames(value)
    except FrameRangeError as exc:
        raise click.BadParameter(str(exc)) from None


def _resolution(ctx, param, value):
    if value is None:
        return None
    try:
        w, h = (int(x) for x in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"must be WIDTHxHEIGHT, e.g. 1280x720, got {value!r}") from None
    if not (8 <= w <= 16384 and 8 <= h <= 16384):
        raise click.BadParameter(f"each side must be in [8, 16384], got {value!r}")
    return w, h


def _aovs(ctx, param, value):
    if value is None:
        return None
    return [] if value.strip().lower() == "none" else [a.strip() for a in value.split(",") if a.strip()]


def _tile(ctx, param, value):
    if value is None:
        return None
    from .tiles import TileSpec
    try:
        return TileSpec.parse(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


def _counts(ctx, param, value):
    try:
        counts = [int(x) for x in value.split(",") if x.strip()]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1:
        raise click.BadParameter(f"a comma list of positive counts, e.g. 1,10,200, got {value!r}")
    return counts


SCENE = click.argument("scene", type=click.Path(dir_okay=False))
DASK = click.option("--dask", "dask_address", default=None, metavar="ADDRESS",
                    help="Run as tasks on Dask: local[:N] (N worker processes here), tcp://HOST:PORT (a running "
                         "scheduler) or a scheduler file; caches and EXRs must be on a filesystem every worker sees.")
TILES = click.option("--tiles", type=click.IntRange(1), default=None,
                     help="With --dask: simulation tasks, one tile of trees each (default: one per worker).")
GPU = click.option("--gpu", is_flag=True, help="With --dask: simulation tasks only on workers started with --resources GPU=1.")
CHUNK = click.option("--chunk", type=click.IntRange(1), default=None,
                     help="With --dask: frames per render task (default: the frames over twice the workers).")
DEVICE = click.option("--device", default=None, help="OpenCL device 'platform[:device]' (index or name part), or numpy.")
FRAMES = click.option("--frames", default=None, callback=_frames,
                      help="Frames: A, A-B, A-BxS or comma lists (default: the scene's time.frames / the cache's).")


def checkpoint_options(command):
    """--checkpoint-every and --checkpoint-minutes: simulate's, and run's for its simulation."""
    command = click.option("--checkpoint-minutes", type=click.FloatRange(0), default=10.0, show_default=True,
                           help="Save the whole state every M minutes of wall time, so that a rerun after a kill "
                                "resumes; never more than 5% of the run (0, with --checkpoint-every 0: never).")(command)
    return click.option("--checkpoint-every", type=click.IntRange(0), default=0, show_default=True,
                        help="Also save the whole state every N frames (0: by time only).")(command)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="clsway")
def main():
    """Forests swaying in wind you draw: simulate (OpenCL) and render (Mitsuba 3)."""


@main.command()
@_exits
def devices():
    """List OpenCL platforms and devices, and the one clsway would pick."""
    from .runtime import describe_devices
    for line in describe_devices():
        click.echo(line)


@main.command()
@SCENE
@click.option("-o", "--output", "output", required=True, type=click.Path(file_okay=False), help="Cache folder to write.")
@FRAMES
@DEVICE
@click.option("--voxels", is_flag=True, help="Also write voxel particle positions in every frame.")
@checkpoint_options
@click.option("--tile", default=None, callback=_tile,
              help="K/N: simulate tile K of N of the forest only, into the cache's tile K (a farm task each; "
                   "all N tiles together give the whole forest's frames, bit for bit).")
@DASK
@TILES
@GPU
@click.option("--quiet", is_flag=True, help="No progress output.")
@_exits
def simulate(scene, output, frames, device, voxels, checkpoint_every, checkpoint_minutes, tile, dask_address, tiles,
             gpu, quiet):
    """Simulate SCENE into a frame cache (resumes: rerun the same command after a kill)."""
    from .jobs import simulate as run_simulate
    _check_dask_options(dask_address, tile=tile, tiles=tiles, gpu=gpu)
    if dask_address:
        from .cache import open_cache
        from .cluster import connect
        with connect(dask_address, quiet=quiet) as client:
            _simulate_on_dask(client, scene, output, frames, device, voxels, checkpoint_every, checkpoint_minutes,
                              tiles, gpu, quiet)
        if not quiet:
            click.echo(f"wrote {len(open_cache(output).frames)} frames to {output}")
        return
    cache = run_simulate(scene, output, frames=frames, device=device, voxels=voxels, progress=not quiet,
                         checkpoint_every=checkpoint_every, checkpoint_minutes=checkpoint_minutes, tile=tile)
    if not quiet:
        if tile is None or tile.count == 1:
            click.echo(f"wrote {len(cache.frames)} frames to {output}")
        else:
            done = sum(1 for frames in cache.tile_frames.values() if frames)
            click.echo(f"wrote tile {tile}: {len(cache.tile_frames[str(tile)])} frames to {output} "
                       f"({done} of {tile.count} tiles have frames; {len(cache.frames)} frames complete)")


def _check_dask_options(dask_address, tile=None, tiles=None, gpu=False, chunk=None) -> None:
    if dask_address and tile is not None:
        raise click.UsageError("--tile runs one tile here; --dask runs all of them as tasks: give one of the two")
    if not dask_address:
        for name, value in (("--tiles", tiles), ("--gpu", gpu), ("--chunk", chunk)):
            if value:
                raise click.UsageError(f"{name} is for --dask runs")


def _report(results, quiet: bool) -> None:
    if quiet:
        return
    for r in results:
        click.echo(f"  {r.name}: {r.seconds:.1f} s on {r.worker}{' (' + r.device + ')' if r.device else ''}, "
                   f"peak RSS {r.peak_rss_bytes / 2**30:.2f} GiB", err=True)


def _simulate_on_dask(client, scene, output, frames, device, voxels, checkpoint_every, checkpoint_minutes, tiles, gpu,
                      quiet) -> None:
    from .cluster import require_device_on_workers, simulate_on_cluster
    if not gpu:
        require_device_on_workers(client, device)
    _report(simulate_on_cluster(client, scene, output, tiles=tiles, frames=frames, device=device, voxels=voxels,
                                checkpoint_every=checkpoint_every, checkpoint_minutes=checkpoint_minutes, gpu=gpu,
                                progress=not quiet), quiet)


def _render_on_dask(client, scene, cache_dir, output, frames, chunk, spp, resolution, full_float, aovs, compression,
                    skip_existing, variant, quiet) -> None:
    """Render tasks always skip complete EXRs: a rerun task (a worker died) resumes its chunk."""
    from .cluster import render_on_cluster
    output = output or f"out/{scene.scene.name}.####.exr"
    results = render_on_cluster(client, scene, cache_dir, output, frames=frames, chunk=chunk, progress=not quiet,
                                spp=spp, resolution=resolution, aovs=aovs, half=not full_float,
                                compression=compression, variant=variant)
    _report(results, quiet)
    if not quiet:
        click.echo(f"rendered {sum(len(r.frames) for r in results)} frames to {output}")


@main.command()
@SCENE
@DEVICE
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as one JSON object.")
@click.option("--tile", default=None, callback=_tile, help="K/N: what tile K of N holds and needs (its own trees and halo).")
@_exits
def info(scene, device, as_json, tile):
    """Build SCENE and print what it holds: trees, templates, lattice sizes, step, build time."""
    from .jobs import info as scene_info
    from .jobs import info_text
    stats = scene_info(scene, device=device, tile=tile)
    click.echo(json.dumps(stats) if as_json else info_text(stats))


def render_options(f):
    for option in reversed([
        click.option("-o", "--output", "output", default=None, help="EXR names with the frame as a run of #: out/forest.####.exr (default: out/<scene name>.####.exr)."),
        FRAMES,
        click.option("--spp", type=click.IntRange(1, 1 << 20), default=None, help="Samples per pixel (default: render.spp)."),
        click.option("--resolution", default=None, callback=_resolution, help="WIDTHxHEIGHT (default: render.resolution)."),
        click.option("--float", "full_float", is_flag=True, help="Write RGBA and AOVs as 32-bit float (default: half; Z is always float)."),
        click.option("--aovs", default=None, callback=_aovs, help="Comma list of Z,N,albedo,tree,wind,vectors,crypto, or none (default: render.aovs)."),
        click.option("--compression", default="zip", type=click.Choice(["zip", "zips", "piz", "none", "dwaa", "dwab", "zstd"]),
                     help="EXR compression."),
        click.option("--skip-existing", is_flag=True, help="Keep frames whose EXR is already complete (resume a render)."),
        click.option("--variant", default=None, help="Mitsuba variant (default: cuda, else llvm, else scalar)."),
        click.option("--quiet", is_flag=True, help="No progress output."),
    ]):
        f = option(f)
    return f


def _render(scene, cache_dir, output, frames, spp, resolution, full_float, aovs, compression, skip_existing, variant,
            quiet, timings=False):
    from .render import render_sequence
    output = output or f"out/{scene.scene.name}.####.exr"
    stats = render_sequence(scene, cache_dir, output, frames=frames, spp=spp, resolution=resolution, aovs=aovs,
                            half=not full_float, compression=compression, skip_existing=skip_existing,
                            progress=not quiet, variant=variant, timings=timings)
    if not quiet:
        click.echo(f"rendered {len(stats.frames)} frames to {output}")


@main.command()
@SCENE
@click.option("--cache", "cache_dir", required=True, type=click.Path(file_okay=False), help="Frame cache written by `clsway simulate`.")
@render_options
@click.option("--timings", is_flag=True, help="Log each frame's seconds by part: placement, hand-over, BVH, beauty, "
              "AOV, ID and Cryptomatte passes, vectors, write (not with --dask: its task results carry them).")
@DASK
@CHUNK
@_exits
def render(scene, cache_dir, dask_address, chunk, timings, **options):
    """Path-trace the frames of a cache to an EXR sequence (Mitsuba 3)."""
    from .scene import load_scene
    _check_dask_options(dask_address, chunk=chunk)
    if dask_address and timings:
        raise click.UsageError("--timings: a render on --dask returns each frame's timings in its task results")
    if dask_address:
        from .cluster import connect
        with connect(dask_address, quiet=options["quiet"]) as client:
            _render_on_dask(client, load_scene(scene), cache_dir, chunk=chunk, **options)
        return
    _render(load_scene(scene), cache_dir, timings=timings, **options)


@main.command()
@SCENE
@click.option("--cache", "cache_dir", default=None, type=click.Path(file_okay=False), help="Cache folder (default: out/<scene name>_cache).")
@DEVICE
@checkpoint_options
@render_options
@DASK
@TILES
@GPU
@CHUNK
@_exits
def run(scene, cache_dir, device, checkpoint_every, checkpoint_minutes, dask_address, tiles, gpu, chunk, **options):
    """Simulate SCENE, then render it: the whole job in one command (both halves resume)."""
    from .jobs import simulate as run_simulate
    from .scene import load_scene
    _check_dask_options(dask_address, tiles=tiles, gpu=gpu, chunk=chunk)
    scene_obj = load_scene(scene)
    cache_dir = cache_dir or f"out/{scene_obj.scene.name}_cache"
    frames = list(options["frames"] or scene_obj.frame_list)
    aovs = scene_obj.render.aovs if options["aovs"] is None else options["aovs"]
    simulated = frames
    if "vectors" in aovs:  # one frame past each end, so that every rendered frame has both motion vectors
        from .cache import open_cache
        try:
            cached = set(open_cache(cache_dir).frames)
        except ClswayError:
            cached = set()
        # not where the range is cached already: a frame added to a cache that holds the range
        # would simulate the range again (from the start or its last checkpoint) for one vector
        if not set(frames) <= cached:
            simulated = with_neighbours(frames)
    if dask_address:
        from .cluster import connect
        with connect(dask_address, quiet=options["quiet"]) as client:
            _simulate_on_dask(client, scene_obj, cache_dir, simulated, device, False, checkpoint_every,
                              checkpoint_minutes, tiles, gpu, options["quiet"])
            _render_on_dask(client, scene_obj, cache_dir, chunk=chunk, **{**options, "frames": frames})
        return
    run_simulate(scene_obj, cache_dir, frames=simulated, device=device, progress=not options["quiet"],
                 checkpoint_every=checkpoint_every, checkpoint_minutes=checkpoint_minutes)
    _render(scene_obj, cache_dir, **{**options, "frames": frames})


@main.command()
@SCENE
@click.option("--exr", "exr_pattern", required=True, help="The rendered EXRs: out/forest.####.exr.")
@click.option("--cache", "cache_dir", default=None, type=click.Path(file_okay=False), help="The frame cache (needed for --wind: the wind particles).")
@click.option("--frames", default=None, callback=_frames, help="Frames (default: every frame of the pattern that exists).")
@click.option("--png", "png_pattern", default=None, help="Write a PNG per frame: out/preview.####.png.")
@click.option("--mp4", "mp4_path", default=None, help="Write the sequence as one MP4.")
@click.option("--wind", "show_wind", is_flag=True, help="Draw the wind paths and the wind particles coloured by stage.")
@click.option("--exposure", type=float, default=0.0, help="Exposure in stops.")
@_exits
def preview(scene, exr_pattern, cache_dir, frames, png_pattern, mp4_path, show_wind, exposure):
    """Tone-mapped PNGs and an MP4 of rendered frames, with the wind drawn over them on request."""
    from .render.preview import preview_sequence
    from .scene import load_scene
    done = preview_sequence(load_scene(scene), exr_pattern, cache_dir, frames, png_pattern, mp4_path, show_wind, exposure)
    click.echo(f"previewed {len(done)} frames" + (f" to {mp4_path}" if mp4_path else ""))


@main.command()
@SCENE
@click.option("-o", "--output", "output", default="out/layout.usda", show_default=True, help="The layout file (.usda, .usdc, .usd).")
@_exits
def layout(scene, output):
    """SCENE's forest as light proxies (trunks, crown hulls), the ground, the camera and the wind
    paths in USD, with no simulation: to draw wind paths over in Blender, Houdini or Maya."""
    from .usd import export_layout
    done = export_layout(scene, output)
    click.echo(f"wrote {output}: {done['trees']} trees, {done['winds']} wind paths" + (", the camera" if done["camera"] else ""))


@main.command()
@SCENE
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True, help="Port to listen on (0: any free one).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on; anything but loopback lets other machines reach the editor (a warning says so).")
@click.option("--no-browser", is_flag=True, help="Print the URL only; do not open a browser.")
@_exits
def edit(scene, port, host, no_browser):
    """Draw SCENE's wind paths in the browser: the forest in plan, each path's curve, road and
    collision space, the trees it reaches, a preview; saves the scene file with its comments kept."""
    from .editor.server import serve
    try:
        serve(scene, port=port, host=host, open_browser=not no_browser, echo=click.echo)
    except OSError as exc:
        raise InputError(f"clsway edit: cannot listen on {host}:{port}: {exc.strerror or exc}") from None


@main.command()
@SCENE
@click.option("--cache", "cache_dir", required=True, type=click.Path(file_okay=False), help="The frame cache to export.")
@click.option("-o", "--output", "output", default="out/forest.usd", show_default=True,
              help="The top layer (.usd, .usdc or .usda); the per-frame clips go beside it in <stem>.clips/.")
@click.option("--frames", default=None, callback=_frames, help="Frames (default: every frame in the cache).")
@click.option("--leaves", type=click.Choice(["simulated", "rendered"]), default="simulated", show_default=True,
              help="The simulation's leaves, or the leaf copies the renderer draws (render.leaf_copies as many).")
@click.option("--velocities/--no-velocities", default=False, show_default=True,
              help="Per-vertex velocities (m/s) beside the points: 12 more bytes a vertex and frame.")
@click.option("--quiet", is_flag=True, help="No progress output.")
@_exits
def usd(scene, cache_dir, output, frames, leaves, velocities, quiet):
    """Export cached frames as a USD geometry cache: per tree bark and leaves meshes, the camera,
    the wind paths, one value clip per frame (ranges exported on different machines stitch)."""
    from .scene import load_scene
    from .usd import export_usd
    stats = export_usd(load_scene(scene), cache_dir, output, frames=frames, leaves=leaves,
                       velocities=velocities, progress=not quiet)
    if not quiet and stats.frames:
        click.echo(f"wrote {len(stats.frames)} frames to {output}: {stats.vertices:,} vertices, "
                   f"{sum(stats.clip_bytes) / len(stats.frames) / 1e6:.1f} MB and "
                   f"{sum(stats.seconds) / len(stats.frames):.2f} s a frame")


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False), default=None, required=False)
@click.option("--trees", default="1", callback=_counts, help="Comma list of tree counts, e.g. 1,10,50,200 (same density as the scene).")
@click.option("--steps", type=click.IntRange(1), default=8, show_default=True, help="Timed steps per count.")
@click.option("--no-numpy", is_flag=True, help="Skip the NumPy reference (it runs at the first count only).")
@DEVICE
@click.option("--json", "as_json", is_flag=True, help="Print the results as one JSON object.")
@_exits
def bench(scene, trees, steps, no_numpy, device, as_json):
    """Time every simulation stage on the device, side by side with the NumPy reference (default
    scene: scenes/paper_forest.toml next to the package, else the built-in defaults)."""
    from . import bench as benchmark
    log = None if as_json else (lambda entry: click.echo(f"... {entry['trees']} trees done", err=True))
    results = benchmark.run(benchmark.load_or_default(scene), trees, steps=steps, numpy=not no_numpy, device=device,
                            log=log)
    click.echo(json.dumps(results) if as_json else benchmark.format_table(results))


@main.command()
@SCENE
@click.option("-o", "--output", "job_file", required=True, type=click.Path(dir_okay=False),
              help="The job template to write (.yaml, or .json).")
@click.option("--cache", "cache_dir", default=None, help="The cache folder the tasks write (default: out/<scene name>_cache).")
@click.option("--exr", "exr_pattern", default=None, help="EXR names (default: out/<scene name>.####.exr).")
@click.option("--tiles", type=click.IntRange(1), default=1, show_default=True, help="Simulation tasks, one tile of trees each.")
@click.option("--chunk", type=click.IntRange(1), default=10, show_default=True, help="Frames per render task.")
@click.option("--usd", "usd_path", default=None, help="Also a USD export step, writing this stage.")
@click.option("--executable", default="clsway", show_default=True, help="The clsway command on the workers.")
@FRAMES
@_exits
def farm(scene, job_file, cache_dir, exr_pattern, tiles, chunk, usd_path, executable, frames):
    """Write an Open Job Description template of the whole job (simulation tiles, then render
    chunks, optionally a USD export): `openjd run`, Deadline Cloud and friends run it."""
    from pathlib import Path

    from .atomic import atomic_write_bytes
    from .farm import job_template, template_text
    from .scene import load_scene
    scene_obj = load_scene(scene)
    absolute = lambda p: str(Path(p).resolve())
    template = job_template(scene_obj, absolute(scene), absolute(cache_dir or f"out/{scene_obj.scene.name}_cache"),
                            absolute(exr_pattern or f"out/{scene_obj.scene.name}.####.exr"), tiles=tiles, chunk=chunk,
                            usd=absolute(usd_path) if usd_path else None, frames=frames, executable=executable)
    text = json.dumps(template, indent=1) + "\n" if job_file.endswith(".json") else template_text(template)
    try:
        atomic_write_bytes(Path(job_file), text.encode())
    except OSError as exc:
        from .errors import OutputError
        raise OutputError(f"{job_file}: cannot write: {exc.strerror or exc}") from None
    click.echo(f"wrote {job_file}: {tiles} simulation tasks, render chunks of {chunk} frames"
               + (", a USD export" if usd_path else ""))


@main.command()
def keys():
    """Print the reference of every scene key (Markdown; docs/keys.md)."""
    from .scene import reference_markdown
    click.echo(reference_markdown())


if __name__ == "__main__":
    main()
