"""Resume after kill -9: the rerun continues from the newest checkpoint and the cache
ends bit-identical to an uninterrupted run on the same device."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import clsway

ROOT = Path(__file__).resolve().parent.parent
SCENE = """
[scene]
name = "resume"
seed = 9
[time]
preroll = 0.1
settle = 0.0
wind_in = 0.0
frames = "1-40"
[trees]
preset = "conifer"
[noise]
gust_amplitude = 1.0
[[wind]]
points = [[-12, 5, 0], [12, 5, 0]]
[[wind.stages]]
births = 40
lifetime = 4.0
[[wind.stages]]
births = 2
split_age = 0.3
lifetime = 1.0
"""


def _cmd(scene, out):
    return [sys.executable, "-m", "clsway", "simulate", str(scene), "-o", str(out), "--checkpoint-every", "4", "--quiet"]


def _frames(out):
    try:
        return json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())["frames"]
    except (OSError, ValueError, KeyError):
        return []


def test_kill_9_then_rerun_gives_the_same_cache(tmp_path, monkeypatch):
    scene = tmp_path / "resume.toml"
    scene.write_text(SCENE)
    env = dict(os.environ)
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert subprocess.run(_cmd(scene, whole), env=env, timeout=600).returncode == 0
    proc = subprocess.Popen(_cmd(scene, killed), env=env)
    deadline = time.time() + 300
    while len(_frames(killed)) < 10 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = _frames(killed)
    assert 10 <= len(written) < 40, f"the kill landed outside the run ({len(written)} frames)"
    assert list((killed / "tiles" / "1-of-1" / "checkpoints").glob("state.*.npz"))
    # the rerun, in-process so that it can show it resumed from the checkpoint
    restored = []
    restore = clsway.Simulation.restore
    monkeypatch.setattr(clsway.Simulation, "restore", lambda self, arrays: (restored.append(True), restore(self, arrays)))
    clsway.simulate(clsway.load_scene(scene), killed, progress=False, checkpoint_every=4)
    monkeypatch.undo()
    assert restored == [True]
    a, b = clsway.open_cache(whole), clsway.open_cache(killed)
    assert a.frames == b.frames == list(range(1, 41))
    for f in a.frames:
        fa, fb = a.frame(f), b.frame(f)
        for name in ("leaf_positions", "branch_positions", "wind_positions", "particle_wind_force"):
            assert np.array_equal(getattr(fa, name), getattr(fb, name)), (f, name)
    assert not [p for p in killed.rglob(".*") if p.is_file()]  # no temporary file survived


def test_checkpoint_restore_continues_bit_for_bit(tmp_path):
    scene = tmp_path / "resume.toml"
    scene.write_text(SCENE)
    s = clsway.load_scene(scene)
    one = clsway.Simulation(s)
    frames = [f.leaf_positions.copy() for f in one.run(range(1, 7))]
    two = clsway.Simulation(s)
    list(two.run(range(1, 4)))
    saved = two.checkpoint()
    three = clsway.Simulation(s)
    three.restore(saved)
    again = [f.leaf_positions.copy() for f in three.run(range(4, 7))]
    for x, y in zip(frames[3:], again):
        assert np.array_equal(x, y)


def test_a_complete_cache_is_not_simulated_again(tmp_path, monkeypatch):
    """`clsway run` again (say with new render keys) finds every frame there and builds nothing."""
    scene = clsway.load_scene(_scene_file(tmp_path))
    clsway.simulate(scene, tmp_path / "c", frames="1-2", progress=False)
    from clsway import jobs

    def refuse(*args, **kwargs):
        raise AssertionError("the simulation was built although every frame is cached")
    monkeypatch.setattr(jobs, "Simulation", refuse)
    assert clsway.simulate(scene, tmp_path / "c", frames="1-2", progress=False).frames == [1, 2]


def _scene_file(tmp_path):
    path = tmp_path / "resume.toml"
    path.write_text(SCENE)
    return path


def _six_frames_and_a_checkpoint(tmp_path):
    """(scene, cache folder, checkpoint path, its arrays) after simulating frames 1-6."""
    scene = clsway.load_scene(_scene_file(tmp_path))
    out = tmp_path / "c"
    clsway.simulate(scene, out, frames="1-6", progress=False, checkpoint_every=2)
    (ckpt,) = (out / "tiles" / "1-of-1" / "checkpoints").glob("state.*.npz")
    with np.load(ckpt) as z:
        return scene, out, ckpt, {k: z[k] for k in z.files}


def test_a_checkpoint_that_does_not_fit_is_a_clear_error(tmp_path):
    scene, out, ckpt, arrays = _six_frames_and_a_checkpoint(tmp_path)
    arrays["leaf_vertex_pos"] = arrays["leaf_vertex_pos"][:-1]  # as if written by another build
    np.savez(ckpt, **arrays)
    manifest = json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())
    manifest["frames"] = [1, 2, 3, 4]  # 5 and 6 missing: resume from the checkpoint at 4
    (out / "tiles" / "1-of-1" / "manifest.json").write_text(json.dumps(manifest))
    import pytest
    with pytest.raises(clsway.CacheError, match=r"state\.\d{4}\.npz: checkpoint does not fit .*leaf_vertex_pos.*delete it"):
        clsway.simulate(scene, out, frames="1-6", progress=False, checkpoint_every=2)


def test_a_checkpoint_of_another_version_is_not_resumed_from(tmp_path, monkeypatch):
    """Written by another clsway (another checkpoint version): not ours to read; the run starts
    over and gives the same frames."""
    scene, out, ckpt, arrays = _six_frames_and_a_checkpoint(tmp_path)
    meta = json.loads(arrays["meta"].tobytes().decode())
    meta["version"] = 1
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(ckpt, **arrays)
    manifest = json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())
    before = clsway.open_cache(out).frame(6).leaf_positions
    manifest["frames"] = [1, 2, 3, 4]
    (out / "tiles" / "1-of-1" / "manifest.json").write_text(json.dumps(manifest))
    restored = []
    monkeypatch.setattr(clsway.Simulation, "restore", lambda self, a: restored.append(True))
    clsway.simulate(scene, out, frames="1-6", progress=False, checkpoint_every=2)
    assert restored == []
    assert np.array_equal(clsway.open_cache(out).frame(6).leaf_positions, before)


def test_checkpoints_stream_field_by_field_and_read_back_whole(tmp_path):
    """A checkpoint is written from row pieces downloaded one at a time (here of at most 4 kB)
    and holds exactly what Simulation.checkpoint() returns; read back lazily from the .npz, it
    restores the run bit for bit."""
    from clsway import jobs

    scene = tmp_path / "resume.toml"
    scene.write_text(SCENE)
    sim = clsway.Simulation(clsway.load_scene(scene))
    list(sim.run(range(1, 3)))
    whole = sim.checkpoint()
    for key, shape, dtype, pieces in sim.checkpoint_stream(chunk_bytes=4096):
        pieces = list(pieces)
        if key in ("counters", "version"):
            continue
        assert all(p.nbytes <= max(4096, p[:1].nbytes) for p in pieces)
        assert len(pieces) > 1 or whole[key].nbytes <= 4096
        got = np.concatenate(pieces) if len(pieces) > 1 else pieces[0]
        assert got.shape == tuple(shape) and got.dtype == dtype
        np.testing.assert_array_equal(got, whole[key])
    jobs._write_checkpoint(tmp_path, sim, "hash")
    path = jobs._latest_checkpoint(tmp_path, "hash", sim.backend.description, 99)[1]
    with np.load(path) as z:
        for key, value in whole.items():
            np.testing.assert_array_equal(z[key], value)
        again = clsway.Simulation(clsway.load_scene(scene))
        again.restore(z)
    want = next(sim.run([3])).leaf_positions
    np.testing.assert_array_equal(next(again.run([3])).leaf_positions, want)


def test_checkpoints_are_due_by_frames_or_by_wall_time_within_five_percent():
    from clsway.jobs import CHECKPOINT_COST_RATIO, checkpoint_due
    assert checkpoint_due(4, 0.0, 0.0, every=4, minutes=0)
    assert not checkpoint_due(3, 1e9, 0.0, every=4, minutes=0)      # by count only
    assert checkpoint_due(1, 600.0, 0.0, every=0, minutes=10)
    assert not checkpoint_due(1000, 599.0, 0.0, every=0, minutes=10)
    # a state that takes 60 s to write waits 19 x 60 s, not 10 min: writing stays 5% of the run
    assert not checkpoint_due(1, 1000.0, 60.0, every=0, minutes=10)
    assert checkpoint_due(1, CHECKPOINT_COST_RATIO * 60.0, 60.0, every=0, minutes=10)
    assert 60.0 / (CHECKPOINT_COST_RATIO * 60.0 + 60.0) == 0.05
    assert not checkpoint_due(10 ** 6, 1e9, 0.0, every=0, minutes=0)  # never


def test_a_checkpoint_by_wall_time_resumes_like_one_by_frames(tmp_path, monkeypatch):
    """Due by time alone (here after any time at all, so the first is written after frame 1;
    the next waits 19 times its write time, far longer than this scene's frames), a checkpoint
    resumes a run cut after it and gives the uninterrupted run's frames."""
    scene = clsway.load_scene(_scene_file(tmp_path))
    whole = clsway.simulate(scene, tmp_path / "whole", frames="1-6", progress=False, checkpoint_minutes=0)
    assert not list((tmp_path / "whole").rglob("state.*.npz"))
    out = tmp_path / "timed"
    clsway.simulate(scene, out, frames="1-6", progress=False, checkpoint_minutes=1e-9)
    (ckpt,) = (out / "tiles" / "1-of-1" / "checkpoints").glob("state.*.npz")
    frame = int(ckpt.name.split(".")[1])
    assert 1 <= frame < 6
    manifest = json.loads((out / "tiles" / "1-of-1" / "manifest.json").read_text())
    manifest["frames"] = list(range(1, frame + 1))
    (out / "tiles" / "1-of-1" / "manifest.json").write_text(json.dumps(manifest))
    restored = []
    restore = clsway.Simulation.restore
    monkeypatch.setattr(clsway.Simulation, "restore", lambda self, arrays: (restored.append(True), restore(self, arrays)))
    clsway.simulate(scene, out, frames="1-6", progress=False, checkpoint_minutes=1e-9)
    assert restored == [True]
    for f in range(frame + 1, 7):
        assert np.array_equal(clsway.open_cache(out).frame(f).leaf_positions, whole.frame(f).leaf_positions)


def test_the_lead_in_to_a_late_first_frame_is_checkpointed_and_resumes(tmp_path, monkeypatch):
    """Asked for frame 6 alone, a run steps through frames 0-5 unseen: a checkpoint due by time
    is written there too (a kill in a long lead-in loses no more than the frames do), and a rerun
    resumes from it to the uninterrupted run's frame 6."""
    scene = clsway.load_scene(_scene_file(tmp_path))
    whole = clsway.simulate(scene, tmp_path / "whole", frames="6", progress=False, checkpoint_minutes=0)
    out = tmp_path / "late"
    clsway.simulate(scene, out, frames="6", progress=False, checkpoint_minutes=1e-9)
    (ckpt,) = (out / "tiles" / "1-of-1" / "checkpoints").glob("state.*.npz")
    assert 1 <= int(ckpt.name.split(".")[1]) < 6  # written in the lead-in: frame 6 was the only one asked for
    np.testing.assert_array_equal(clsway.open_cache(out).frame(6).leaf_positions, whole.frame(6).leaf_positions)
    manifest_path = out / "tiles" / "1-of-1" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["frames"] = []
    manifest_path.write_text(json.dumps(manifest))
    restored = []
    restore = clsway.Simulation.restore
    monkeypatch.setattr(clsway.Simulation, "restore", lambda self, arrays: (restored.append(True), restore(self, arrays)))
    clsway.simulate(scene, out, frames="6", progress=False, checkpoint_minutes=1e-9)
    assert restored == [True]
    np.testing.assert_array_equal(clsway.open_cache(out).frame(6).leaf_positions, whole.frame(6).leaf_positions)


def test_a_cache_continued_by_other_kernels_is_refused_naming_the_file(tmp_path, monkeypatch):
    """Frames simulated by one version of the kernels and then more by another would not be one
    simulation: the cache records its kernels' digests and refuses, naming what changed. With
    nothing left to simulate (new render keys, say) it is simply read."""
    import shutil
    from clsway.errors import CacheError
    from clsway.kernel_source import kernel_dir
    scene_path = tmp_path / "resume.toml"
    scene_path.write_text(SCENE)
    scene = clsway.load_scene(scene_path)
    original = tmp_path / "kernels_a"
    shutil.copytree(kernel_dir(), original)
    monkeypatch.setenv("CLSWAY_KERNEL_DIR", str(original))
    clsway.simulate(scene, tmp_path / "cache", frames="1-2", progress=False)
    edited = tmp_path / "kernels_b"
    shutil.copytree(original, edited)
    (edited / "leaves.cl").write_text((edited / "leaves.cl").read_text() + "\n/* a later edit */\n")
    monkeypatch.setenv("CLSWAY_KERNEL_DIR", str(edited))
    try:
        clsway.simulate(scene, tmp_path / "cache", frames="1-3", progress=False)
    except CacheError as exc:
        assert "leaves.cl" in str(exc) and "other kernels" in str(exc) and "wind.cl" not in str(exc)
    else:
        raise AssertionError("a cache continued by other kernels was not refused")
    assert clsway.simulate(scene, tmp_path / "cache", frames="1-2", progress=False).frames == [1, 2]
