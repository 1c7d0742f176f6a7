"""Faults a farm job meets: each gives one clear message, a non-zero exit, and leaves
earlier output intact."""
import errno
import json

import numpy as np
import pytest
from click.testing import CliRunner

import clsway
from clsway.cli import main

SMALL = """
[scene]
name = "faults"
seed = 2
[time]
preroll = 0.05
settle = 0.0
wind_in = 0.0
frames = "1-3"
[trees]
preset = "conifer"
"""


def _cli(*args):
    return CliRunner().invoke(main, list(args))


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SMALL)
    return path


def test_output_under_a_file_exits_1_naming_it(scene_file, tmp_path):
    blocker = tmp_path / "plain_file"
    blocker.write_text("x")
    result = _cli("simulate", str(scene_file), "-o", str(blocker / "cache"), "--quiet")
    assert result.exit_code == 1 and str(blocker) in result.output and "Traceback" not in result.output


def test_a_full_disk_stops_cleanly_and_keeps_the_frames_written(scene_file, tmp_path, monkeypatch):
    out = tmp_path / "cache"
    assert _cli("simulate", str(scene_file), "-o", str(out), "--frames", "1-2", "--quiet").exit_code == 0
    before = {p.name: p.read_bytes() for p in (out / "tiles" / "1-of-1" / "frames").iterdir()}
    import clsway.cache as cache_module
    real = cache_module.atomic_write_bytes

    def full(path, data):
        if "frame.0003" in str(path):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data)
    monkeypatch.setattr(cache_module, "atomic_write_bytes", full)
    result = _cli("simulate", str(scene_file), "-o", str(out), "--quiet")
    assert result.exit_code == 1 and "No space left on device" in result.output and "frame.0003" in result.output
    assert {p.name: p.read_bytes() for p in (out / "tiles" / "1-of-1" / "frames").iterdir()} == before
    assert json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())["frames"] == [1, 2]
    assert not [p for p in out.rglob(".*") if p.is_file()]


def test_a_cache_from_another_version_is_refused(scene_file, tmp_path):
    out = tmp_path / "cache"
    assert _cli("simulate", str(scene_file), "-o", str(out), "--frames", "1", "--quiet").exit_code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["version"] = 1
    (out / "manifest.json").write_text(json.dumps(manifest))
    result = _cli("simulate", str(scene_file), "-o", str(out), "--quiet")
    assert result.exit_code == 1 and "cache format version 1" in result.output
    with pytest.raises(clsway.CacheError, match="version 1"):
        clsway.open_cache(out)


def test_an_empty_forest_and_a_bad_path_exit_2(tmp_path):
    for text, message in [("[forest]\ncount = 0\n", "forest.count: must be >= 1"),
                          ("[[wind]]\npoints = [[1, 2, 3]]\n", "wind[0].points: a wind path needs at least 2 points"),
                          ("[[wind]]\npoints = [[1, 2, 3], [1, 2, 3]]\n", "zero length"),
                          ("[noise]\namplitude = nan\n", "noise.amplitude: must be a finite number"),
                          ("[time\n", "invalid TOML")]:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        result = _cli("simulate", str(path), "-o", str(tmp_path / "out"), "--quiet")
        assert result.exit_code == 2 and message in result.output, (text, result.output)
        assert not (tmp_path / "out").exists()


def test_the_watchdog_keeps_every_good_frame(scene_file, tmp_path):
    """A NaN that appears at frame 3 stops the run there; frames 1-2 are in the cache, whole."""
    out = tmp_path / "cache"
    import clsway.sim as sim_module
    real = sim_module.Simulation._frame

    def poisoned(self, index, voxels, seconds):
        if index == 3:
            self.state.write("leaf_vertex_pos", np.full((self.dims["leaf_vertices"], 3), np.nan, np.float32))
        return real(self, index, voxels, seconds)
    mp = pytest.MonkeyPatch()
    mp.setattr(sim_module.Simulation, "_frame", poisoned)
    try:
        result = _cli("simulate", str(scene_file), "-o", str(out), "--quiet")
    finally:
        mp.undo()
    assert result.exit_code == 1 and "frame 3" in result.output and "leaves" in result.output
    cache = clsway.open_cache(out)
    clean = clsway.simulate(clsway.load_scene(scene_file), tmp_path / "clean", frames="1-2", progress=False)
    assert cache.frames == [1, 2]
    for f in (1, 2):  # the good frames are whole: what an unpoisoned run writes
        assert np.array_equal(cache.frame(f).leaf_positions, clean.frame(f).leaf_positions)


def test_the_frame_writer_writes_in_order_and_hands_on_its_error():
    """Frames are written one behind the simulation, in order; a write's error reaches the
    simulating thread at its next put (or drain), and nothing after it is written."""
    from clsway.errors import CacheError
    from clsway.jobs import FrameWriter

    class Writer:
        written = []

        def write_frame(self, frame):
            if frame == 3:
                raise CacheError("frame.0003.npz: cannot write: No space left on device")
            self.written.append(frame)

    out = FrameWriter(Writer())
    for f in (1, 2):
        out.put(f)
    out.drain()
    assert Writer.written == [1, 2]
    out.put(3)
    with pytest.raises(CacheError, match="frame.0003"):
        for f in range(4, 100):  # the error arrives within one frame of the failed write
            out.put(f)
            out.drain()
    out.close()
    assert Writer.written == [1, 2]
