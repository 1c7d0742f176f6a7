import re
from pathlib import Path

import numpy as np
import pytest

import clsway
from clsway.scene import reference_markdown, scene_from_dict

ROOT = Path(__file__).resolve().parent.parent


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "scenes").glob("*.toml")))
def test_shipped_scenes_load(name):
    """Every scene shipped loads, names itself after its file (the cache and render names follow
    it), has frames to make, and places all the trees it asks for (forest_2000's sampling of
    its large area takes 40 s, so it stops at loading)."""
    scene = clsway.load_scene(ROOT / "scenes" / name)
    assert scene.scene.name == Path(name).stem and scene.frame_list and scene.trees
    if scene.forest.count <= 200:
        from clsway.forest import build_forest
        forest = build_forest(scene)
        assert forest.tree_count == scene.forest.count and len(forest.templates) >= len(scene.trees)
        assert np.isfinite(forest.tree_transform).all()


def test_defaults_and_python_api_build_the_same_scene(tmp_path):
    p = write(tmp_path, '[scene]\nseed = 3\n[forest]\ncount = 4\narea = [30, 30]\n[[trees]]\npreset = "conifer"\n')
    from_file = clsway.load_scene(p)
    in_code = clsway.Scene(scene=clsway.SceneInfo(seed=3), forest=clsway.ForestSpec(count=4, area=(30, 30)),
                           trees=[clsway.TreeSpec(preset="conifer")]).validate()
    assert from_file == in_code
    assert from_file.hash() == in_code.hash()
    assert in_code.forest.area == (30.0, 30.0) and isinstance(in_code.forest.area[0], float)


@pytest.mark.parametrize("text, message", [
    ("[trees]\nheight = -1\n", "s.toml: trees.height: must be > 0, got -1"),
    ("[[trees]]\n[[trees]]\nheight = -1\n", "s.toml: trees[1].height: must be > 0, got -1"),
    ("[trees]\nhieght = 3\n", "s.toml: trees.hieght: unknown key (did you mean 'height'?)"),
    ("[forrest]\ncount = 3\n", "s.toml: forrest: unknown section (did you mean 'forest'?)"),
    ("[forest]\ncount = \"many\"\n", "s.toml: forest.count: must be an integer, got string 'many'"),
    ("[forest]\ncount = 0\n", "s.toml: forest.count: must be >= 1, got 0"),
    ("[forest]\narea = [1, 2, 3]\n", "s.toml: forest.area: must be an array of 2 values, got 3"),
    ("[forest]\narea = [10, -2]\n", "s.toml: forest.area: must be >= 0, got [10.0, -2.0]"),
    ("[forest]\nrandom_yaw = 1\n", "s.toml: forest.random_yaw: must be true or false, got integer 1"),
    ("[scene]\nfidelity = \"papr\"\n", "s.toml: scene.fidelity: must be one of 'improved', 'paper', got 'papr' (did you mean 'paper'?)"),
    ("[time]\nfps = nan\n", "s.toml: time.fps: must be a finite number, got nan"),
    ("[time]\nframes = \"9-1\"\n", "s.toml: time.frames: frame range '9-1': '9-1' ends before it starts"),
    ("[trees]\nleaf_grid = [1, 4]\n", "s.toml: trees.leaf_grid: must be >= 2, got [1, 4]"),
    ("[trees]\nobj = \"missing.obj\"\n", "s.toml: trees.obj: file not found"),
    ("trees = []\n", "s.toml: trees: needs at least one species, got none"),
    ("trees = 3\n", "s.toml: trees: must be a table or an array of tables, got integer"),
    ("forest = 3\n", "s.toml: forest: must be a table, got integer"),
    ("[forest\ncount = 3\n", "s.toml: invalid TOML"),
])
def test_validation_names_file_key_and_problem(tmp_path, text, message):
    p = write(tmp_path, text)
    with pytest.raises(clsway.SceneError) as info:
        clsway.load_scene(p)
    assert message in str(info.value)
    assert str(info.value).startswith(str(p))
    # the key it carries is the one its message names, and only a file that is not TOML has none
    assert str(info.value).startswith(f"{p}: {info.value.field}: ") if info.value.key else "invalid TOML" in message


@pytest.mark.parametrize("text, key", [
    ("[forest]\ncount = 3\nspacing = 2\n", ("forest", "spacing")),
    ("[forest]\nrandom_yaw = 1\n", ("forest", "random_yaw")),
    ("[forest]\ncount = 0\n", ("forest", "count")),
    ("[[trees]]\n[[trees]]\nheight = -1\n", ("trees", 1, "height")),
    ("[noize]\n", ("noize",)),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, nan]]\n", ("wind", 0, "points", 1, 2)),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind.stages]]\nlifetme = 3\n", ("wind", 0, "stages", 0, "lifetme")),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind.stages]]\nlifetime = 1\n[[wind.stages]]\nsplit_age = 2\n",
     ("wind", 0, "stages", 1, "split_age")),
    ("[[wind]]\npoints = [[0, 1, 2]]\n", ("wind", 0, "points")),
    ("[time]\nsubsteps = 1\n[noise]\nrate = 10\n", ("noise", "rate")),
    ("[render]\nsun_intensity = 2\n", ("render", "sun_intensity")),
    ("[[wind]]\ncurve = 'missing.usda'\n", ("wind", 0, "curve")),  # clsway.usd_curves' own message
], ids=["unknown key", "bad type", "out of range", "second species", "unknown section", "array element",
        "stage's unknown key", "stage against its parent", "wind path", "across sections", "replaced key",
        "curve file"])
def test_a_refusal_carries_the_key_it_refuses(tmp_path, text, key):
    with pytest.raises(clsway.SceneError) as info:
        clsway.load_scene(write(tmp_path, text))
    assert info.value.key == key, str(info.value)


def test_a_refusal_of_a_whole_file_carries_no_key(tmp_path):
    with pytest.raises(clsway.SceneError) as info:
        clsway.load_scene(write(tmp_path, "[forest\n"))
    assert info.value.key == () and info.value.field is None


def test_missing_file_and_python_errors(tmp_path):
    with pytest.raises(clsway.SceneError, match="file not found"):
        clsway.load_scene(tmp_path / "nope.toml")
    with pytest.raises(clsway.SceneError, match=r"<python scene>: forest.min_spacing: must be > 0, got -2"):
        clsway.Scene(forest=clsway.ForestSpec(min_spacing=-2)).validate()
    with pytest.raises(clsway.SceneError, match="trees: needs at least one species"):
        scene_from_dict({"trees": []})


def test_hash_depends_on_values_not_formatting(tmp_path):
    a = clsway.load_scene(write(tmp_path, "[forest]\ncount = 2\narea = [20, 20]\n", "a.toml"))
    b = clsway.load_scene(write(tmp_path, "# comment\n[forest]\narea = [20.0, 20.0]\ncount = 2\n", "b.toml"))
    c = clsway.load_scene(write(tmp_path, "[forest]\ncount = 3\narea = [20, 20]\n", "c.toml"))
    assert a.hash() == b.hash() != c.hash()


def test_docs_keys_documents_every_key():
    keys = (ROOT / "docs" / "keys.md").read_text()
    assert reference_markdown() in keys, "docs/keys.md is stale: run `make keys` (clsway keys > docs/keys.md)"
    for row in reference_markdown().splitlines()[2:]:
        key = re.match(r"\| `([^`]+)`", row)[1]
        assert f"`{key}`" in keys


def test_noise_band_must_fit_the_noise_rate(tmp_path):
    """Improved fidelity samples the noise at 2 x fps (12 Hz at 6 fps: Nyquist 6 Hz, f_max 2.4 Hz
    by default), else fps where 2 x fps does not divide the step rate; paper fidelity at the step rate (24 Hz: f_max 4.8 Hz); noise.rate must divide
    the step rate."""
    base = "[time]\nfps = 6\nsubsteps = 4\n[lattice]\nk_link = 50\n"
    with pytest.raises(clsway.SceneError, match=r"noise.f_max: must be <= the noise's Nyquist frequency 6 Hz"):
        clsway.load_scene(write(tmp_path, base + "[noise]\nf_max = 20\n"))
    improved = clsway.load_scene(write(tmp_path, base))
    assert (improved.noise_rate, improved.noise_stride, improved.noise_f_max) == (12.0, 2, pytest.approx(2.4))
    paper = clsway.load_scene(write(tmp_path, "[scene]\nfidelity = \"paper\"\n" + base))
    assert (paper.noise_rate, paper.noise_stride, paper.noise_f_max) == (24.0, 1, pytest.approx(4.8))
    assert clsway.load_scene(write(tmp_path, base + "[noise]\nrate = 24\n")).noise_stride == 1
    with pytest.raises(clsway.SceneError, match=r"noise.rate: must divide the step rate 24 Hz .* got 10"):
        clsway.load_scene(write(tmp_path, base + "[noise]\nrate = 10\n"))
    odd = clsway.load_scene(write(tmp_path, "[time]\nsubsteps = 3\n"))
    assert odd.noise_rate == 24.0 and odd.noise_stride == 3  # 2 x fps does not divide 72 Hz; fps does
    assert clsway.Scene().validate().noise_rate == 24.0  # the default 3 substeps
    assert clsway.load_scene(write(tmp_path, "[time]\nsubsteps = 4\n")).noise_rate == 48.0
    with pytest.raises(clsway.SceneError, match=r"noise.f_max: must be > noise.f_min"):
        clsway.load_scene(write(tmp_path, "[noise]\nf_min = 5\nf_max = 1\n"))


def test_unstable_lattice_step_is_refused(tmp_path):
    with pytest.raises(clsway.SceneError, match=r"lattice.k_link: 400 is unstable at the time step 0.04167 s \(needs <= 75\); lower lattice.k_link or raise time.substeps"):
        clsway.load_scene(write(tmp_path, "[time]\nsubsteps = 1\n"))


# Wind keys ---------------------------------------------------------------------------------

WIND_TOML = """
[[wind]]
points = [[-20, 4, 0], [0, 5, 3], [20, 4, 0]]
speed = 7
[[wind.stages]]
births = 100
[[wind.stages]]
births = 2
split_age = 0.3
"""


def test_wind_paths_and_stages_load(tmp_path):
    from clsway import load_scene
    p = tmp_path / "w.toml"
    p.write_text(WIND_TOML)
    s = load_scene(p)
    assert len(s.wind) == 1 and s.wind[0].speed == 7.0 and s.wind[0].points[1] == (0.0, 5.0, 3.0)
    assert [st.births for st in s.wind[0].stages] == [100, 2] and s.wind[0].stages[1].split_age == 0.3
    assert s.hash() != load_scene_text(tmp_path, WIND_TOML.replace("speed = 7", "speed = 8")).hash()


def load_scene_text(tmp_path, text):
    from clsway import load_scene
    p = tmp_path / "x.toml"
    p.write_text(text)
    return load_scene(p)


@pytest.mark.parametrize("text, message", [
    ("[[wind]]\npoints = [[0, 1, 2]]\n", "wind\\[0\\].points: a wind path needs at least 2 points, got 1"),
    ("[[wind]]\npoints = [[0, 1, 2], [0, 1, 2]]\n", "wind\\[0\\].points: a wind path has zero length"),
    ("[[wind]]\npoints = [[0, 1], [0, 1]]\n", r"wind\[0\].points\[0\]: must be an array of 3 values"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\nspeed = -1\n", "wind\\[0\\].speed: must be > 0"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, nan]]\n", r"wind\[0\].points\[1\]\[2\]: must be a finite number"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind.stages]]\nbirths = 5\nlifetme = 3\n",
     r"wind\[0\].stages\[0\].lifetme: unknown key \(did you mean 'lifetime'\?\)"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind.stages]]\nlifetime = 1\n[[wind.stages]]\nsplit_age = 2\n",
     r"wind\[0\].stages\[1\].split_age: must be below the lifetime of stage 1"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\nstages = []\n", "wind\\[0\\].stages: needs at least one stage"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind.stages]]\ncone = 95\n", r"wind\[0\].stages\[0\].cone: must be in \[0, 90\)"),
    ("[[wind]]\npoints = [[0, 1, 2], [5, 1, 2]]\n[[wind]]\nkind = 'bezier'\npoints = [[0, 1, 2], [5, 1, 2]]\n",
     r"wind\[1\].kind: must be one of"),
])
def test_bad_wind_keys_are_named(tmp_path, text, message):
    from clsway import SceneError
    with pytest.raises(SceneError, match=message):
        load_scene_text(tmp_path, text)


def test_forest_positions_must_match_count(tmp_path):
    from clsway import SceneError, Simulation
    s = load_scene_text(tmp_path, "[forest]\ncount = 3\npositions = [[0, 0], [10, 0]]\n")
    with pytest.raises(SceneError, match="forest.positions: 2 positions for forest.count = 3"):
        Simulation(s)


@pytest.mark.parametrize("text, key", [
    ("[forest]\ncount = 3\npositions = [[0, 0], [5, 5]]\n", ("forest", "positions")),
    ("[forest]\ncount = 30\narea = [10, 10]\nmin_spacing = 5\n", ("forest", "count")),
    ("[forest]\ncount = 2\narea = [1e5, 1e5]\nmin_spacing = 0.01\n", ("forest", "min_spacing")),
], ids=["positions", "too many trees", "too many candidates"])
def test_a_refusal_past_the_loader_carries_its_key(tmp_path, text, key):
    """The forest's own refusals (placing the trees, after the loader has passed the file) point
    at their key too, so the editor can show them beside it."""
    from clsway.forest import build_forest
    scene = clsway.load_scene(write(tmp_path, text))
    with pytest.raises(clsway.SceneError) as info:
        build_forest(scene)
    assert info.value.key == key and str(info.value).startswith(f"{scene.source}: {info.value.field}: ")
