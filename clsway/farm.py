"""Farm job templates: ``clsway farm SCENE -o job.yaml`` writes an Open Job Description template
(``jobtemplate-2023-09``, which Deadline Cloud runs and openjd-cli runs locally) of the whole job:
a step of simulation tiles (``clsway simulate --tile K/N``), a dependent step of render chunks
(contiguous frame ranges, ``TASK_CHUNKING``) and, on request, a USD export. Every task is the
plain CLI, so what a farm runs is what a user types; other managers (Deadline 10, OpenCue,
Tractor) take the same commands (README, "Farms and clusters")."""
from __future__ import annotations

from pathlib import Path

from .errors import InputError
from .frames import with_neighbours
from .scene import Scene, load_scene


def frame_ranges(frames: list[int]) -> str:
    """``frames`` as an OpenJD range expression (contiguous runs, comma separated: 1-10,20-30)."""
    frames = sorted(set(int(f) for f in frames))
    runs, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            runs.append(f"{start}-{f}" if f > start else f"{start}")
            start = None
    return ",".join(runs)


def _simulated_frames(scene: Scene, frames: list[int]) -> list[int]:
    """With motion vectors, one frame past each end too (as ``clsway run`` does)."""
    return with_neighbours(frames) if "vectors" in scene.render.aovs else frames


def job_template(scene: Scene | str | Path, scene_file: str, cache_dir: str, output: str, tiles: int = 1,
                 chunk: int = 10, usd: str | None = None, frames=None, executable: str = "clsway") -> dict:
    """The template as a dict (see the module's doc). ``tiles``: simulation tasks (at most one
    per tree); ``chunk``: frames per render task; ``usd``: also export a USD stage there."""
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    frame_list = sorted(frames) if frames else scene.frame_list
    if not 1 <= tiles <= scene.forest.count:
        raise InputError(f"--tiles: between 1 and forest.count ({scene.forest.count}), got {tiles}")
    if chunk < 1:
        raise InputError(f"--chunk: at least 1, got {chunk}")

    def step(name: str, parameters: list, args: list, depends: list[str] = ()) -> dict:
        out = {"name": name,
               "script": {"actions": {"onRun": {"command": "{{Param.Clsway}}", "args": args}}}}
        if parameters:
            out["parameterSpace"] = {"taskParameterDefinitions": parameters}
        if depends:
            out["dependencies"] = [{"dependsOn": d} for d in depends]
        return out

    common = ["{{Param.SceneFile}}"]
    simulate_args = ["simulate", *common, "-o", "{{Param.CacheDir}}", "--frames", frame_ranges(_simulated_frames(scene, frame_list)),
                     "--quiet"]
    if tiles > 1:
        simulate_args[-1:-1] = ["--tile", f"{{{{Task.Param.Tile}}}}/{tiles}"]
    steps = [
        step("Simulate", [{"name": "Tile", "type": "INT", "range": f"1-{tiles}"}], simulate_args),
        step("Render", [{"name": "Frame", "type": "CHUNK[INT]", "range": frame_ranges(frame_list),
                         "chunks": {"defaultTaskCount": int(chunk), "rangeConstraint": "CONTIGUOUS"}}],
             ["render", *common, "--cache", "{{Param.CacheDir}}", "-o", "{{Param.Output}}",
              "--frames", "{{Task.Param.Frame}}", "--skip-existing", "--quiet"], ["Simulate"]),
    ]
    if usd:
        steps.append(step("ExportUSD", [], ["usd", *common, "--cache", "{{Param.CacheDir}}", "-o", "{{Param.Usd}}",
                                            "--frames", frame_ranges(frame_list), "--quiet"], ["Simulate"]))
    parameters = [
        {"name": "SceneFile", "type": "PATH", "objectType": "FILE", "dataFlow": "IN", "default": scene_file,
         "description": "The scene (TOML)."},
        {"name": "CacheDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "OUT", "default": cache_dir,
         "description": "The frame cache: on a filesystem every worker sees."},
        {"name": "Output", "type": "STRING", "default": output, "description": "EXR names, the frame as a run of #."},
        {"name": "Clsway", "type": "STRING", "default": executable, "description": "The clsway command on the workers."},
    ]
    if usd:
        parameters.append({"name": "Usd", "type": "PATH", "objectType": "FILE", "dataFlow": "OUT", "default": usd,
                           "description": "The USD stage to export."})
    return {"specificationVersion": "jobtemplate-2023-09", "extensions": ["TASK_CHUNKING"],
            "name": f"clsway {scene.scene.name}", "parameterDefinitions": parameters, "steps": steps}


def template_text(template: dict) -> str:
    """YAML (what farm tools and people read); JSON where the output name ends in .json."""
    import yaml
    return yaml.safe_dump(template, sort_keys=False, width=120)
