"""The ``clsway`` command: parse, call the library, map errors to exit codes.

Exit codes: 0 done; 1 runtime failure (device, cache, I/O); 2 bad input (scene, frame range).
"""
from __future__ import annotations

import sys

import click

from . import __version__
from .cache import CacheError
from .frames import parse_frames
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
@click.option("--quiet", is_flag=True, help="No progress output.")
def simulate(scene, output, frames, device, voxels, quiet):
    """Simulate SCENE into a frame cache."""
    from .jobs import simulate as run_simulate
    try:
        frame_list = _frames_option(frames)
        cache = run_simulate(scene, output, frames=frame_list, device=device, voxels=voxels, progress=not quiet)
    except click.BadParameter as exc:
        _fail(f"--frames: {exc.message}", 2)
    except SceneError as exc:
        _fail(str(exc), 2)
    except (DeviceError, CacheError, SimulationError) as exc:
        _fail(str(exc), 1)
    if not quiet:
        click.echo(f"wrote {len(cache.frames)} frames to {output}")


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
    for w in stats.get("winds", []):
        size = " x ".join(f"{x:.0f}" for x in w["space_size"])
        click.echo(f"  wind {w['index']}: path {w['length']:.1f} m, pool {w['slots']:,} particles "
                   f"(steady state needs {w['needed']:,}), collision space {size} m in {w['cells']:,} cells of "
                   f"{w['cell_edge']:.2f} m, {w['trees_inside']} trees inside")


@main.command()
def keys():
    """Print the reference of every scene key (Markdown)."""
    click.echo(reference_markdown())


if __name__ == "__main__":
    main()
