"""The ``clsway`` command: parse, call the library, map errors to exit codes.

Exit codes: 0 done; 1 runtime failure (device, cache, I/O); 2 bad input (scene, frame range).
"""
from __future__ import annotations

import sys

import click

from . import __version__
from .cache import CacheError
from .frames import parse_frames
from .render.exr import COMPRESSIONS
from .runtime import DeviceError
from .scene import SceneError, reference_markdown
from .sim import SimulationError


def _fail(message: str, code: int):
    click.echo(f"clsway: error: {message}", err=True)
    sys.exit(code)


def _frames_option(value):
    if value is None:
        return None
    try:
        return parse_frames(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="clsway")
def main():
    """Forests swaying in wind you draw: simulate (OpenCL) and render (Mitsuba 3)."""


@main.command()
def devices():
    """List OpenCL platforms and devices, and the one clsway would pick."""
    from .runtime import list_devices, select_device
    try:
        infos = list_devices()
        chosen = select_device()
    except DeviceError as exc:
        _fail(str(exc), 1)
    for d in infos:
        mark = "*" if d.name == chosen.name.strip() and d.platform == chosen.platform.name.strip() else " "
        click.echo(f"{mark} {d.spec:5s} {d.platform} | {d.name} | {d.kind} | {d.compute_units} CU | {d.global_mem_mb} MiB")
    click.echo("(* = default; choose with --device or CLSWAY_DEVICE='platform[:device]')")


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "output", required=True, type=click.Path(file_okay=False), help="Cache folder to write.")
@click.option("--frames", default=None, help="Frames to simulate: A, A-B, A-BxS or comma lists (default: the scene's time.frames).")
@click.option("--device", default=None, help="OpenCL device 'platform[:device]' (index or name part).")
@click.option("--voxels", is_flag=True, help="Also write voxel particle positions in every frame.")
@click.option("--checkpoint-every", type=click.IntRange(0), default=24, show_default=True,
              help="Save the whole state every N frames, so that a rerun after a kill resumes (0: never).")
@click.option("--quiet", is_flag=True, help="No progress output.")
def simulate(scene, output, frames, device, voxels, checkpoint_every, quiet):
    """Simulate SCENE into a frame cache (resumes: rerun the same command after a kill)."""
    cache = _simulate(scene, output, frames, device, voxels, checkpoint_every, quiet)
    if not quiet:
        click.echo(f"wrote {len(cache.frames)} frames to {output}")


def _simulate(scene, output, frames, device, voxels, checkpoint_every, quiet):
    """Run the simulation job, mapping its errors to exit codes (2: bad input, 1: runtime)."""
    from .jobs import simulate as run_simulate
    try:
        return run_simulate(scene, output, frames=_frames_option(frames), device=device, voxels=voxels,
                            progress=not quiet, checkpoint_every=checkpoint_every)
    except click.BadParameter as exc:
        _fail(f"--frames: {exc.message}", 2)
    except SceneError as exc:
        _fail(str(exc), 2)
    except (DeviceError, CacheError, SimulationError) as exc:
        _fail(str(exc), 1)


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--device", default=None, help="OpenCL device 'platform[:device]' (index or name part).")
@click.option("--json", "as_json", is_flag=True, help="Print the statistics as one JSON object.")
def info(scene, device, as_json):
    """Build SCENE and print what it holds: trees, templates, lattice sizes, step, build time."""
    import json

    from .scene import load_scene
    from .sim import Simulation
    try:
        stats = Simulation(load_scene(scene), device=device).stats
    except SceneError as exc:
        _fail(str(exc), 2)
    except DeviceError as exc:
        _fail(str(exc), 1)
    if as_json:
        click.echo(json.dumps(stats))
        return
    click.echo(f"{stats['trees']} trees on {stats['device']} ({stats['fidelity']} fidelity), "
               f"step {stats['dt'] * 1000:.2f} ms, {stats['leaf_substeps']} leaf substeps")
    for t in stats["templates"]:
        la = t["lattice"]
        click.echo(f"  {t['name']}: {t['branch_polygons']:,} branch / {t['leaf_polygons']:,} leaf polygons, "
                   f"{t['leaves']:,} leaves, {t['bones']:,} bones; lattice h {la['h']:.3f} m, "
                   f"{' x '.join(map(str, la['dims']))} voxels, {la['particles']:,} particles")
    click.echo(f"  forest: {stats['voxel_particles']:,} voxel particles, {stats['leaf_vertices']:,} leaf and "
               f"{stats['branch_vertices']:,} branch vertices; built in {stats['build_seconds']['total']} s")
    mem = stats["device_memory_estimate"]
    click.echo(f"  device memory: about {mem['total'] / 2**30:.2f} GiB of {mem['device'] / 2**30:.1f} GiB ("
               + ", ".join(f"{k} {v / 2**30:.2f}" for k, v in mem.items() if k not in ("total", "device")) + ")")
    for w in stats.get("winds", []):
        size = " x ".join(f"{x:.0f}" for x in w["space_size"])
        click.echo(f"  wind {w['index']}: path {w['length']:.1f} m, pool {w['slots']:,} particles "
                   f"(steady state needs {w['needed']:,}), collision space {size} m in {w['cells']:,} cells of "
                   f"{w['cell_edge']:.2f} m, {w['trees_inside']} trees inside")


def _resolution(value):
    if value is None:
        return None
    try:
        w, h = (int(x) for x in value.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"must be WIDTHxHEIGHT, e.g. 1280x720, got {value!r}") from None
    if not (8 <= w <= 16384 and 8 <= h <= 16384):
        raise click.BadParameter(f"each side must be in [8, 16384], got {value!r}")
    return w, h


def _aovs(value):
    if value is None:
        return None
    return [] if value.strip().lower() == "none" else [a.strip() for a in value.split(",") if a.strip()]


def render_options(f):
    for option in reversed([
        click.option("-o", "--output", "output", default=None, help="EXR names with the frame as a run of #: out/forest.####.exr (default: out/<scene name>.####.exr)."),
        click.option("--frames", default=None, help="Frames: A, A-B, A-BxS or comma lists (default: the cache's / the scene's)."),
        click.option("--spp", type=click.IntRange(1, 1 << 20), default=None, help="Samples per pixel (default: render.spp)."),
        click.option("--resolution", default=None, help="WIDTHxHEIGHT (default: render.resolution)."),
        click.option("--float", "full_float", is_flag=True, help="Write RGBA and AOVs as 32-bit float (default: half; Z is always float)."),
        click.option("--aovs", default=None, help="Comma list of Z,N,albedo,tree,wind, or none (default: render.aovs)."),
        click.option("--compression", default="zip", type=click.Choice(list(COMPRESSIONS)), help="EXR compression."),
        click.option("--skip-existing", is_flag=True, help="Keep frames whose EXR is already complete (resume a render)."),
        click.option("--variant", default=None, help="Mitsuba variant (default: cuda, else llvm, else scalar)."),
        click.option("--quiet", is_flag=True, help="No progress output."),
    ]):
        f = option(f)
    return f


def _render(scene_obj, cache_dir, output, frames, spp, resolution, full_float, aovs, compression, skip_existing,
            variant, quiet):
    from .render import ExrError, render_sequence
    try:
        output = output or f"out/{scene_obj.scene.name}.####.exr"
        stats = render_sequence(scene_obj, cache_dir, output, frames=_frames_option(frames), spp=spp,
                                resolution=_resolution(resolution), aovs=_aovs(aovs), half=not full_float,
                                compression=compression, skip_existing=skip_existing, progress=not quiet,
                                variant=variant)
    except click.BadParameter as exc:
        _fail(exc.message, 2)
    except (SceneError, ValueError) as exc:
        _fail(str(exc), 2)
    except (CacheError, ExrError, RuntimeError) as exc:
        _fail(str(exc), 1)
    if not quiet:
        click.echo(f"rendered {len(stats.frames)} frames to {output}")


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--cache", "cache_dir", required=True, type=click.Path(file_okay=False), help="Frame cache written by `clsway simulate`.")
@render_options
def render(scene, cache_dir, **options):
    """Path-trace the frames of a cache to an EXR sequence (Mitsuba 3)."""
    from .scene import load_scene
    try:
        scene_obj = load_scene(scene)
    except SceneError as exc:
        _fail(str(exc), 2)
    _render(scene_obj, cache_dir, **options)


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--cache", "cache_dir", default=None, type=click.Path(file_okay=False), help="Cache folder (default: out/<scene name>_cache).")
@click.option("--device", default=None, help="OpenCL device 'platform[:device]' for the simulation.")
@click.option("--checkpoint-every", type=click.IntRange(0), default=24, show_default=True,
              help="Simulation state saved every N frames, for resuming after a kill (0: never).")
@render_options
def run(scene, cache_dir, device, checkpoint_every, **options):
    """Simulate SCENE, then render it: the whole job in one command (both halves resume)."""
    from .scene import load_scene
    try:
        scene_obj = load_scene(scene)
    except SceneError as exc:
        _fail(str(exc), 2)
    cache_dir = cache_dir or f"out/{scene_obj.scene.name}_cache"
    _simulate(scene_obj, cache_dir, options["frames"], device, False, checkpoint_every, options["quiet"])
    _render(scene_obj, cache_dir, **options)


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--exr", "exr_pattern", required=True, help="The rendered EXRs: out/forest.####.exr.")
@click.option("--cache", "cache_dir", default=None, type=click.Path(file_okay=False), help="The frame cache (needed for --wind: the wind particles).")
@click.option("--frames", default=None, help="Frames (default: every frame of the pattern that exists).")
@click.option("--png", "png_pattern", default=None, help="Write a PNG per frame: out/preview.####.png.")
@click.option("--mp4", "mp4_path", default=None, help="Write the sequence as one MP4.")
@click.option("--wind", "show_wind", is_flag=True, help="Draw the wind paths and the wind particles coloured by stage.")
@click.option("--exposure", type=float, default=0.0, help="Exposure in stops.")
def preview(scene, exr_pattern, cache_dir, frames, png_pattern, mp4_path, show_wind, exposure):
    """Tone-mapped PNGs and an MP4 of rendered frames, with the wind drawn over them on request."""
    from .render import ExrError, frame_path
    from .render.exr import existing_frames
    from .render.preview import preview_frame, write_mp4, write_png
    from .scene import load_scene
    from .wind import WindPath
    try:
        scene_obj = load_scene(scene)
        frame_path(exr_pattern, 0)
        if png_pattern:
            frame_path(png_pattern, 0)
        frame_list = _frames_option(frames)
    except click.BadParameter as exc:
        _fail(f"--frames: {exc.message}", 2)
    except (SceneError, ValueError) as exc:
        _fail(str(exc), 2)
    if not png_pattern and not mp4_path:
        _fail("preview: give --png PATTERN and/or --mp4 FILE", 2)
    if frame_list is None:
        frame_list = existing_frames(exr_pattern)
    if not frame_list:
        _fail(f"preview: no EXR matches {exr_pattern}", 1)
    if show_wind and not cache_dir:
        _fail("preview: --wind needs --cache (the wind particles live in the frame cache)", 2)
    from .cache import open_cache
    try:
        cache = open_cache(cache_dir) if show_wind else None
        paths = [WindPath(w.points, w.kind) for w in scene_obj.wind] if show_wind else []

        def images():
            for f in frame_list:
                frame = cache.frame(f) if cache else None
                image = preview_frame(frame_path(exr_pattern, f), exposure, paths,
                                      frame.wind_positions if frame is not None else None,
                                      frame.wind_stage if frame is not None else None,
                                      sky_intensity=scene_obj.render.sky_intensity)
                if png_pattern:
                    write_png(frame_path(png_pattern, f), image)
                yield image

        if mp4_path:
            write_mp4(mp4_path, images(), scene_obj.time.fps)
        else:
            for _ in images():
                pass
    except (ExrError, CacheError, OSError) as exc:
        _fail(str(exc), 1)
    click.echo(f"previewed {len(frame_list)} frames" + (f" to {mp4_path}" if mp4_path else ""))


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False), default=None, required=False)
@click.option("--trees", default="1", help="Comma list of tree counts, e.g. 1,10,50,200 (same density as the scene).")
@click.option("--steps", type=click.IntRange(1), default=8, show_default=True, help="Timed steps per count.")
@click.option("--no-numpy", is_flag=True, help="Skip the NumPy reference (it runs at the first count only).")
@click.option("--device", default=None, help="OpenCL device 'platform[:device]'.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as one JSON object.")
def bench(scene, trees, steps, no_numpy, device, as_json):
    """Time every simulation stage on the device, side by side with NumPy (default scene:
    scenes/paper_forest.toml next to the package, else the built-in defaults)."""
    import json
    from pathlib import Path

    from . import bench as benchmark
    from .scene import Scene, load_scene
    try:
        counts = [int(x) for x in trees.split(",") if x.strip()]
        if not counts or min(counts) < 1:
            raise ValueError
    except ValueError:
        _fail(f"--trees: a comma list of positive counts, got {trees!r}", 2)
    try:
        if scene is None:
            default = Path(__file__).resolve().parent.parent / "scenes" / "paper_forest.toml"
            scene_obj = load_scene(default) if default.is_file() else Scene().validate()
        else:
            scene_obj = load_scene(scene)
        log = None if as_json else (lambda entry: click.echo(f"... {entry['trees']} trees done", err=True))
        results = benchmark.run(scene_obj, counts, steps=steps, numpy=not no_numpy, device=device, log=log)
    except SceneError as exc:
        _fail(str(exc), 2)
    except DeviceError as exc:
        _fail(str(exc), 1)
    click.echo(json.dumps(results) if as_json else benchmark.format_table(results))


@main.command()
def keys():
    """Print the reference of every scene key (Markdown)."""
    click.echo(reference_markdown())


if __name__ == "__main__":
    main()
