"""`clsway edit`: the scene document (comments kept, untouched saves byte-identical, stale files
refused), the server's guards (token, Host, Origin, bad and oversized bodies), the loader's own
errors, the trees the wind reaches against a simulation; and, where Debian's Chromium and
Playwright are installed, the page driven with pointer events."""
import contextlib
import dataclasses
import difflib
import json
import shutil
import threading
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway.editor.document import SceneDocument, StaleFile
from clsway.editor.server import MAX_BODY, host_headers, start
from clsway.errors import SceneError
from clsway.path import WindPath
from clsway.scene import WindSpec, WindStageSpec

ROOT = Path(__file__).resolve().parent.parent
SCENES = sorted((ROOT / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=[p.name for p in SCENES])
def test_an_untouched_load_and_save_is_byte_identical(path, tmp_path):
    copy = tmp_path / path.name
    shutil.copy(path, copy)
    doc = SceneDocument(copy)
    doc.save(doc.winds(), doc.digest)
    assert copy.read_bytes() == path.read_bytes()


def test_a_save_writes_only_the_changed_lines_and_keeps_every_comment(tmp_path):
    scene = tmp_path / "forest.toml"
    shutil.copy(ROOT / "scenes" / "forest.toml", scene)
    before = scene.read_text()
    doc = SceneDocument(scene)
    winds = doc.winds()
    winds[0]["points"][1] = [-7.25, 6.5, -5.125]
    winds[0]["speed"] = 7.5
    winds[0]["stages"][1]["cone"] = 12.0
    doc.save(winds, doc.digest)
    after = scene.read_text()
    data = tomllib.loads(after)
    assert data["wind"][0]["points"][1] == [-7.25, 6.5, -5.125] and data["wind"][0]["speed"] == 7.5
    assert data["wind"][0]["stages"][1]["cone"] == 12.0
    comments = [line for line in before.splitlines() if line.lstrip().startswith("#")]
    assert all(line in after.splitlines() for line in comments)
    changed = [line for line in difflib.unified_diff(before.splitlines(), after.splitlines(), lineterm="", n=0)
               if line[:1] in "+-" and not line.startswith(("+++", "---"))]
    assert len(changed) == 6, changed  # points, speed, cone: each one line out, one in
    assert clsway.load_scene(scene).wind[0].speed == 7.5


def test_a_stale_file_is_refused_and_nothing_is_lost(tmp_path):
    scene = tmp_path / "corridor.toml"
    shutil.copy(ROOT / "scenes" / "wind_corridor.toml", scene)
    doc = SceneDocument(scene)
    loaded = doc.digest
    scene.write_text(scene.read_text() + "\n# edited elsewhere\n")
    edited = scene.read_bytes()
    winds = doc.winds()
    winds[0]["speed"] = 9.0
    with pytest.raises(StaleFile, match="changed on disk"):
        doc.save(winds, loaded)
    assert scene.read_bytes() == edited


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("edit")
    scene = folder / "wind_corridor.toml"
    shutil.copy(ROOT / "scenes" / "wind_corridor.toml", scene)
    running = start(scene, 0)
    yield running, scene
    running.stop()


def request(running, path, body=None, headers=None, raw=None, token=True):
    base = running.url.split("/?")[0]
    h = {"X-Clsway-Token": running.token} if token else {}
    h.update(headers or {})
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    if data is not None:
        h.setdefault("Content-Type", "application/json")
    req = urllib.request.Request(base + path, data=data, headers=h, method="POST" if data is not None else "GET")
    try:
        with urllib.request.urlopen(req, timeout=120) as f:
            return f.status, json.loads(f.read() or b"{}")
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"{}")


def test_requests_need_the_token_the_host_and_a_local_origin(server):
    running, _ = server
    port = running.server.server_address[1]
    assert running.server.server_address[0] == "127.0.0.1"
    assert request(running, "/api/scene")[0] == 200
    status, body = request(running, "/api/scene", token=False)
    assert status == 403 and "token" in body["error"]
    status, body = request(running, "/api/scene", headers={"X-Clsway-Token": "guess"})
    assert status == 403
    status, body = request(running, "/api/scene", headers={"Host": f"evil.example:{port}"})
    assert status == 403 and "Host" in body["error"]
    status, body = request(running, "/api/evaluate", {"winds": []}, headers={"Origin": "http://evil.example"})
    assert status == 403 and "Origin" in body["error"]
    assert request(running, "/api/evaluate", {"winds": []}, headers={"Origin": f"http://127.0.0.1:{port}"})[0] == 200
    with urllib.request.urlopen(running.url, timeout=30) as f:  # the page: no script from elsewhere
        assert "default-src 'self'" in f.headers["Content-Security-Policy"]
        assert running.token in f.read().decode()


def test_bad_json_and_oversized_bodies_get_a_400_and_the_server_goes_on(server):
    running, scene = server
    before = scene.read_bytes()
    status, body = request(running, "/api/save", raw=b"{not json")
    assert status == 400 and "not JSON" in body["error"]
    status, body = request(running, "/api/save", raw=b"x" * (MAX_BODY + 1))
    assert status == 400 and "at most" in body["error"]
    status, body = request(running, "/api/save", {"winds": "all of them", "digest": "x"})
    assert status == 400
    assert request(running, "/api/scene")[0] == 200
    assert scene.read_bytes() == before


def test_a_value_the_loader_refuses_comes_back_with_its_message_and_nothing_is_written(server):
    running, scene = server
    before = scene.read_bytes()
    _, data = request(running, "/api/scene")
    winds = data["winds"]
    winds[0]["speed"] = -1.0
    status, body = request(running, "/api/evaluate", {"winds": winds})
    assert status == 200 and not body["ok"] and body["field"] == "wind[0].speed"
    assert str(scene) in body["error"] and "must be > 0" in body["error"]
    status, body = request(running, "/api/save", {"winds": winds, "digest": data["digest"]})
    assert not body["ok"] and body["field"] == "wind[0].speed"
    assert scene.read_bytes() == before


@pytest.mark.parametrize("change, field", [
    (lambda w: w[0]["stages"][1].update(cone=95.0), "wind[0].stages[1].cone"),
    (lambda w: w[0].update(capacity=-1), "wind[0].capacity"),
    (lambda w: w[0].update(points=[[0.0, 6.0, 0.0]]), "wind[0].points"),
    (lambda w: w[0].update(source=5), "wind"),  # the editor's own refusal, which names no file
], ids=["stage key", "key the old form lacked", "key edited in the plan", "the winds"])
def test_the_page_is_told_the_key_refused(server, change, field):
    running, _ = server
    _, data = request(running, "/api/scene")
    winds = data["winds"]
    change(winds)
    status, body = request(running, "/api/evaluate", {"winds": winds})
    assert status == 200 and not body["ok"] and body["field"] == field, body


def test_the_plan_draws_the_projects_own_curve(server):
    running, _ = server
    _, data = request(running, "/api/scene")
    assert len(data["forest"]["trees"]) == 12
    wind = data["winds"][0]
    path = WindPath(np.array(wind["points"], float), wind["kind"])
    curve = np.array(data["plan"][0]["curve"])
    arc = np.arange(len(curve)) * data["plan"][0]["spacing"]
    assert np.abs(curve - path.position(arc)).max() < 1e-3  # the table the page draws is WindPath's


def test_the_trees_highlighted_are_the_ones_the_simulation_hits():
    """The corridor: the z = 0 row, not the z = 20 row; against the wind's push on each tree in
    a real simulation of the scene (a tree is hit where its push is over 2% of the largest)."""
    from clsway.plan import forest_plan, wind_plan
    scene = clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml")
    trees = forest_plan(scene)["trees"]
    reached = set(wind_plan(scene, trees)[0]["reached"])
    z = {t["index"]: round(t["z"]) for t in trees}
    assert reached == {k for k, v in z.items() if v == 0}
    scene.time.preroll, scene.time.settle, scene.time.wind_in = 0.0, 0.0, 0.0
    sim = clsway.Simulation(scene.validate())
    frame = next(sim.run([2]))
    push = np.bincount(sim.build.particles.element_tree, frame.particle_wind_force, sim.dims["trees"])
    hit = set(np.flatnonzero(push > 0.02 * push.max()).tolist())
    assert hit == reached and not {k for k, v in z.items() if v == 20} & hit


# ---- the page, in a real browser ----------------------------------------------------------------
def _browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return None, "playwright is not installed (pip install playwright; never `playwright install`)"
    if chromium is None:
        return None, "no chromium on PATH (apt-get install chromium, which `make` does as root)"
    return chromium, ""


CHROMIUM, NO_BROWSER = _browser()
needs_browser = pytest.mark.skipif(CHROMIUM is None, reason=f"browser tests skipped: {NO_BROWSER}")


@contextlib.contextmanager
def editor_page(running):
    """The editor's page in Chromium, loaded; yields it and the script errors it raised."""
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        # the page's own CSP forbids eval, which Playwright's waits use: bypassed for the test only
        page = browser.new_page(viewport={"width": 1400, "height": 820}, bypass_csp=True)
        errors = []
        page.on("pageerror", lambda e: errors.append(f"{e}: {e.stack}"))
        page.goto(running.url)
        page.wait_for_function("window.editor && window.editor.ready", timeout=120_000)
        try:
            yield page, errors
        finally:
            browser.close()


def settled(page):
    """Wait until the server has judged the page's latest edit."""
    page.wait_for_function("window.editor.evaluated !== undefined && !document.hidden", timeout=30_000)
    page.wait_for_timeout(400)


@needs_browser
def test_the_page_draws_edits_refuses_and_saves(tmp_path):
    scene = tmp_path / "wind_corridor.toml"
    shutil.copy(ROOT / "scenes" / "wind_corridor.toml", scene)
    original = scene.read_text()
    running = start(scene, 0)
    try:
        with editor_page(running) as (page, errors):
            assert page.evaluate("window.editor.scene.forest.trees.length") == 12
            canvas = page.locator("#plan").bounding_box()

            def at(x, z):
                sx, sz = page.evaluate(f"window.editor.toScreen({x}, {z})")
                return canvas["x"] + sx, canvas["y"] + sz

            # draw a new path of three points with the pointer
            page.click("#add-path")
            for x, z in ((-20.0, 14.0), (0.0, 13.0), (20.0, 14.0)):
                page.mouse.click(*at(x, z))
            settled(page)
            assert page.evaluate("window.editor.winds.length") == 2
            assert page.evaluate("window.editor.winds[1].points.length") == 3
            # drag the middle point 4 m down-plan (+z)
            page.mouse.move(*at(0.0, 13.0))
            page.mouse.down()
            page.mouse.move(*at(0.0, 15.0), steps=4)
            page.mouse.move(*at(0.0, 16.0), steps=4)
            page.mouse.up()
            settled(page)
            assert page.evaluate("window.editor.winds[1].points[1]")[2] == pytest.approx(16.0, abs=0.3)
            # insert a point on the curve between the first two, then delete it, then undo the delete
            curve = page.evaluate("window.editor.plan[1].curve")
            q = curve[len(curve) // 4]
            page.mouse.click(*at(q[0], q[2]))
            settled(page)
            assert page.evaluate("window.editor.winds[1].points.length") == 4
            inserted = page.evaluate("window.editor.winds[1].points[1]")
            assert inserted[0] == pytest.approx(q[0], abs=0.01)
            page.keyboard.press("Delete")
            settled(page)
            assert page.evaluate("window.editor.winds[1].points.length") == 3
            page.keyboard.press("Control+z")
            settled(page)
            assert page.evaluate("window.editor.winds[1].points.length") == 4
            drawn = page.evaluate("window.editor.winds[1].points")
            # a bad speed: the loader's message beside the field, the file untouched
            page.fill("#wind-speed", "-1")
            page.press("#wind-speed", "Enter")
            page.locator("#fields .problem").wait_for(timeout=30_000)
            message = page.inner_text("#fields .problem")
            assert "wind[1].speed" in message and "must be > 0" in message
            page.click("#save")
            page.wait_for_function("document.getElementById('status').textContent.startsWith('not saved')")
            assert scene.read_text() == original
            page.fill("#wind-speed", "5.5")
            page.press("#wind-speed", "Enter")
            settled(page)
            page.click("#save")
            page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')", timeout=30_000)
            page.screenshot(path=str(tmp_path / "editor.png"))
        assert not errors, errors
        data = tomllib.loads(scene.read_text())
        assert len(data["wind"]) == 2 and data["wind"][1]["speed"] == 5.5
        np.testing.assert_allclose(data["wind"][1]["points"], drawn, atol=5e-4)  # as drawn, to the millimetre
        after = scene.read_text().splitlines()
        assert all(line in after for line in original.splitlines() if line.lstrip().startswith("#"))
        assert after[: len(original.splitlines())] == original.splitlines()  # the original's lines untouched
    finally:
        running.stop()


OWN_WIDGETS = {"points", "curve", "prim", "stages"}  # the plan view, the curve file's banner, the stages' table


@needs_browser
def test_the_form_a_new_stage_and_a_new_path_come_from_the_loaders_keys(tmp_path):
    """The page names no key of its own: every key clsway.scene declares for a wind (but those with
    their own widget) and for a stage is in the form, and new stages and paths take the declared
    defaults, so that a key added to the loader shows up without touching editor.js."""
    scene = tmp_path / "wind_corridor.toml"
    shutil.copy(ROOT / "scenes" / "wind_corridor.toml", scene)
    running = start(scene, 0)
    wind_keys = [f.name for f in dataclasses.fields(WindSpec) if f.name not in OWN_WIDGETS]
    stage_keys = [f.name for f in dataclasses.fields(WindStageSpec)]
    paper = [dataclasses.asdict(s) for s in WindSpec().stages]
    assert {"start_frame", "capacity"} <= set(wind_keys) and len(paper) == 3
    try:
        with editor_page(running) as (page, errors):
            names = page.eval_on_selector_all("#fields [name]", "inputs => inputs.map(i => i.name)")
            assert names == wind_keys
            shown = dict(zip(names, page.eval_on_selector_all("#fields [name]", "inputs => inputs.map(i => i.value)")))
            wind = running.editor.document.winds()[0]
            for name in wind_keys:
                want, got = wind[name], shown[name]
                if want is None or isinstance(want, str):
                    assert got == (want or ""), name
                else:
                    assert float(got) == want, name
            row = page.eval_on_selector_all("#stages [name^='stage-0-']", "inputs => inputs.map(i => i.name)")
            assert row == [f"stage-0-{name}" for name in stage_keys]
            # a key the page once lacked: the loader's refusal beside its field
            page.fill("#wind-capacity", "-1")
            page.press("#wind-capacity", "Enter")
            page.locator("#fields .problem").wait_for(timeout=30_000)
            assert page.get_attribute("#fields .problem", "data-field") == "wind[0].capacity"
            assert "must be >= 0" in page.inner_text("#fields .problem")
            page.fill("#wind-capacity", "0")
            page.press("#wind-capacity", "Enter")
            settled(page)
            # down to one stage, then three new ones: the default stages of their numbers, the last past them
            page.click("#remove-stage")
            page.click("#remove-stage")
            for _ in range(3):
                page.click("#add-stage")
            settled(page)
            assert page.evaluate("window.editor.winds[0].stages") == [paper[0] | {"lifetime": 10.0}, paper[1], paper[2], paper[2]]
            # no path left: a new one is the declared default wind
            page.click("#remove-path")
            page.click("#add-path")
            settled(page)
            from clsway.editor.document import wind_dict
            assert page.evaluate("window.editor.winds") == [wind_dict(WindSpec())]
        assert not errors, errors
    finally:
        running.stop()


def test_a_path_from_a_curve_file_stays_there_until_baked(tmp_path):
    text = (ROOT / "scenes" / "wind_corridor.toml").read_text()
    start = text.index("points = [[")
    end = text.index("\n", start)
    shutil.copy(ROOT / "tests" / "fixtures" / "dcc" / "road_bezier.usda", tmp_path / "road.usda")
    scene = tmp_path / "corridor.toml"
    scene.write_text(text[:start] + 'curve = "road.usda"' + text[end:])
    original = scene.read_bytes()
    doc = SceneDocument(scene)
    winds = doc.winds()
    assert winds[0]["curve"] == "road.usda" and len(winds[0]["points"]) > 4
    doc.save(winds, doc.digest)  # untouched: the points stay in the curve file
    assert scene.read_bytes() == original
    from_curve = clsway.load_scene(scene).hash()
    winds[0]["curve"] = ""  # the page's "bake into the scene"
    doc.save(winds, doc.digest)
    data = tomllib.loads(scene.read_text())
    assert "curve" not in data["wind"][0] and len(data["wind"][0]["points"]) == len(winds[0]["points"])
    assert clsway.load_scene(scene).hash() == from_curve  # the same points: the same simulation


TWO_WINDS = """[scene]
name = "two roads"

[[trees]]
preset = "broadleaf"

[[wind]]
# the first road: its own comment
points = [[-10, 5, 0], [10, 5, 0]]
speed = 5.0

[[wind]]
# the second road
points = [[-10, 6, 8], [10, 6, 8]]
speed = 7.0
"""


def test_removing_the_first_of_two_winds_deletes_its_table_and_keeps_the_second_whole(tmp_path):
    scene = tmp_path / "two.toml"
    scene.write_text(TWO_WINDS)
    doc = SceneDocument(scene)
    winds = doc.winds()
    assert [w["source"] for w in winds] == [0, 1]
    doc.save(winds[1:], doc.digest)  # the page's "remove path" on wind[0]
    after = scene.read_text()
    assert "the first road" not in after and "# the second road" in after
    data = tomllib.loads(after)
    assert len(data["wind"]) == 1 and data["wind"][0]["speed"] == 7.0 and data["wind"][0]["points"][0] == [-10, 6, 8]
    with pytest.raises(SceneError, match="in order"):
        doc.scene_with([{**doc.winds()[0], "source": 5}])


def test_the_page_cannot_name_a_curve_file_the_scene_does_not(tmp_path):
    scene = tmp_path / "two.toml"
    scene.write_text(TWO_WINDS)
    before = scene.read_bytes()
    doc = SceneDocument(scene)
    winds = doc.winds()
    winds[0]["curve"] = str(ROOT / "tests" / "fixtures" / "dcc" / "road_bezier.usda")
    with pytest.raises(SceneError, match="not a curve this scene names"):
        doc.save(winds, doc.digest)
    winds[0]["curve"], winds[0]["prim"] = "", "/root/anything"
    with pytest.raises(SceneError, match="prim without a curve"):
        doc.scene_with(winds)
    assert scene.read_bytes() == before


def test_a_file_changed_on_disk_is_reloaded_by_the_next_scene_request(tmp_path):
    scene = tmp_path / "corridor.toml"
    shutil.copy(ROOT / "scenes" / "wind_corridor.toml", scene)
    running = start(scene, 0)
    try:
        _, first = request(running, "/api/scene")
        scene.write_text(scene.read_text().replace("speed = 6.0", "speed = 6.5", 1))
        _, second = request(running, "/api/scene")
        assert second["digest"] != first["digest"] and second["winds"][0]["speed"] == 6.5
        second["winds"][0]["speed"] = 7.0
        status, body = request(running, "/api/save", {"winds": second["winds"], "digest": second["digest"]})
        assert status == 200 and body["ok"], body
        assert clsway.load_scene(scene).wind[0].speed == 7.0
        status, body = request(running, "/api/save", {"winds": []}, headers={"Content-Length": "\u00b2"})
        assert status == 400
    finally:
        running.stop()


def test_host_headers_name_this_server_only():
    local = host_headers("127.0.0.1", 8765)
    assert local >= {"127.0.0.1:8765", "localhost:8765", "[::1]:8765"} and "evil.example:8765" not in local
    assert "127.0.0.1" not in local  # a bare host only on port 80
    assert "localhost" in host_headers("127.0.0.1", 80)
    import socket
    wildcard = host_headers("0.0.0.0", 8765)
    assert f"{socket.gethostname()}:8765" in wildcard and not any(h.startswith("0.0.0.0") for h in wildcard)


def test_the_real_preview_simulates_the_reached_trees():
    from clsway.editor.preview import run_preview
    scene = clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml")
    done = []
    result = run_preview(scene, [0, 4], frames=3, progress=lambda d, t: done.append((d, t)))
    assert [t["index"] for t in result["trees"]] == [0, 4] and done[-1] == (3, 3)
    lean = {t["index"]: t["lean_cm"] for t in result["trees"]}
    assert lean[0] > 1.0 > lean[4] > 0.0  # the road's tree bends into the wind, the other barely but moves


def test_a_cancelled_preview_stops_at_the_frame_it_was_on(monkeypatch):
    """The test holds the real preview at its first frame and cancels it there, so that it cannot
    finish before the cancel lands: it must say so and simulate no frame after it."""
    from clsway.editor import preview as previews
    held, release = threading.Event(), threading.Event()
    simulate = previews.run_preview

    def held_at_the_first_frame(scene, trees, progress, cancelled):
        def progress_then_hold(done, total):
            progress(done, total)
            if done == 1:
                held.set()
                release.wait(timeout=300)
        return simulate(scene, trees, progress=progress_then_hold, cancelled=cancelled)

    monkeypatch.setattr(previews, "run_preview", held_at_the_first_frame)
    preview = previews.Preview()
    preview.start(clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml"), [0])
    try:
        assert held.wait(timeout=300), preview.status()
        assert preview.status()["state"] == "running"
        preview.cancel()
    finally:
        release.set()
    preview._thread.join(timeout=300)
    status = preview.status()
    assert status["state"] == "cancelled" and status["done"] == 1 < status["total"], status



def test_the_preview_simulates_no_leaves_and_its_branches_move_the_same():
    """The preview builds its trees without leaves (nothing reads them back: the lattice drives
    the bones and the leaves ride on both), so its branches move bit for bit as with them."""
    from clsway.editor.preview import preview_scene
    scene = preview_scene(clsway.load_scene(ROOT / "scenes" / "wind_corridor.toml"))
    runs = {}
    for leaves in (True, False):
        sim = clsway.Simulation(scene, trees=np.array([0, 4], np.int32), leaves=leaves)
        runs[leaves] = [(f.branch_positions.copy(), f.leaf_positions.shape[0]) for f in sim.run(range(1, 4))]
    assert runs[True][0][1] > 0 and all(n == 0 for _, n in runs[False])
    for (with_leaves, _), (without, _) in zip(runs[True], runs[False]):
        np.testing.assert_array_equal(with_leaves, without)
