"""Farm managers: `clsway farm` writes an Open Job Description template that openjd-model
validates and expands into the plain CLI's commands (simulation tiles, then contiguous render
chunks, then an optional USD export); `clsway simulate --tile K/N` is the task they run."""

import pytest
import yaml

from test_cli import TINY, clsway

openjd = pytest.importorskip("openjd.model")


def _expand(template: dict) -> dict[str, list[list[str]]]:
    """Each step's tasks as the argument lists the farm runs (parameters substituted)."""
    job_template = openjd.decode_job_template(template=template, supported_extensions=["TASK_CHUNKING"])
    job = openjd.create_job(job_template=job_template, job_parameter_values={})
    params = {f"Param.{p['name']}": p["default"] for p in template["parameterDefinitions"]}
    out = {}
    for step, spec in zip(job.steps, template["steps"]):
        args = spec["script"]["actions"]["onRun"]["args"]
        spaces = list(openjd.StepParameterSpaceIterator(space=step.parameterSpace)) if step.parameterSpace else [{}]
        tasks = []
        for task in spaces:
            values = {**params, **{f"Task.Param.{k}": v.value for k, v in task.items()}}
            expanded = []
            for a in args:
                for name, value in values.items():
                    a = a.replace("{{" + name + "}}", str(value))
                expanded.append(a)
            tasks.append(expanded)
        out[step.name] = tasks
    assert [s.get("dependencies") for s in template["steps"][1:]] == [[{"dependsOn": "Simulate"}]] * (len(out) - 1)
    return out


def test_the_job_template_validates_and_expands_to_the_cli(tmp_path):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.replace('frames = "1-2"', 'frames = "1-25"').replace('preset = "conifer"\n',
                     'preset = "conifer"\n[forest]\ncount = 6\narea = [30, 30]\n') + '[render]\naovs = ["Z"]\n')
    job = tmp_path / "job.yaml"
    r = clsway("farm", scene, "-o", job, "--tiles", 3, "--chunk", 10, "--usd", tmp_path / "f.usd", "--cache", tmp_path / "c")
    assert r.returncode == 0, r.stderr
    template = yaml.safe_load(job.read_text())
    assert template["specificationVersion"] == "jobtemplate-2023-09" and template["extensions"] == ["TASK_CHUNKING"]
    tasks = _expand(template)
    cache = str((tmp_path / "c").resolve())
    assert tasks["Simulate"] == [["simulate", str(scene.resolve()), "-o", cache, "--frames", "1-25", "--tile", f"{k}/3",
                                  "--quiet"] for k in (1, 2, 3)]
    chunks = [tuple(int(x) for x in t[t.index("--frames") + 1].split("-")) for t in tasks["Render"]]
    # contiguous, covering the frames, at most the chunk size each (OpenJD evens them out: 9, 8, 8)
    assert chunks[0][0] == 1 and chunks[-1][-1] == 25 and all(b[0] == a[-1] + 1 for a, b in zip(chunks, chunks[1:]))
    assert len(chunks) == 3 and all(c[-1] - c[0] + 1 <= 10 for c in chunks)
    assert all(t[:4] == ["render", str(scene.resolve()), "--cache", cache] and "--skip-existing" in t for t in tasks["Render"])
    assert tasks["ExportUSD"] == [["usd", str(scene.resolve()), "--cache", cache, "-o", str((tmp_path / "f.usd").resolve()),
                                   "--frames", "1-25", "--quiet"]]


def test_with_motion_vectors_the_tiles_simulate_one_frame_past_each_end(tmp_path):
    scene = tmp_path / "v.toml"
    scene.write_text(TINY.replace('frames = "1-2"', 'frames = "3-8,10"') + '[render]\naovs = ["vectors"]\n')
    r = clsway("farm", scene, "-o", tmp_path / "job.json", "--chunk", 4)
    assert r.returncode == 0, r.stderr
    import json
    tasks = _expand(json.loads((tmp_path / "job.json").read_text()))
    simulate = tasks["Simulate"][0]
    assert simulate[simulate.index("--frames") + 1] == "2-8,10-11"  # as `clsway run` simulates and "--tile" not in simulate
    # chunks of at most 4, evened out by OpenJD, never spanning the gap at 9
    assert [t[t.index("--frames") + 1] for t in tasks["Render"]] == ["3-5", "6-8", "10-10"]


def test_the_cli_runs_a_tile_and_refuses_bad_tiles(tmp_path):
    scene = tmp_path / "t.toml"
    scene.write_text(TINY.replace('preset = "conifer"\n', 'preset = "conifer"\n[forest]\ncount = 2\npositions = [[0, 0], [6, 0]]\n'))
    r = clsway("simulate", scene, "-o", tmp_path / "c", "--tile", "2/2")
    assert r.returncode == 0, r.stderr
    assert "wrote tile 2/2: 2 frames" in r.stdout and "1 of 2 tiles have frames; 0 frames complete" in r.stdout
    r = clsway("info", scene, "--tile", "2/2")
    assert r.returncode == 0 and "tile 2/2: own trees 1, halo trees 1" in r.stdout, r.stdout + r.stderr
    for bad, message in (("3/2", "between 1 and the count"), ("2", "expected K/N")):
        r = clsway("simulate", scene, "-o", tmp_path / "d", "--tile", bad)
        assert r.returncode == 2 and message in r.stderr
    r = clsway("simulate", scene, "-o", tmp_path / "d", "--tile", "1/3")
    assert r.returncode == 2 and "3 tiles for 2 trees" in r.stderr and not (tmp_path / "d").exists()
    r = clsway("simulate", scene, "-o", tmp_path / "d", "--tile", "1/2", "--dask", "local:1")
    assert r.returncode == 2 and "give one of the two" in r.stderr
    r = clsway("farm", scene, "-o", tmp_path / "j.yaml", "--tiles", 3)
    assert r.returncode == 2 and "forest.count" in r.stderr and not (tmp_path / "j.yaml").exists()
