"""Fuzzing the scene loader: whatever a file holds, the user gets a SceneError naming what is
wrong, never a traceback."""
import copy
import math
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from clsway.scene import SECTIONS, SceneError, load_scene, scene_from_dict
import dataclasses

ROOT = Path(__file__).resolve().parent.parent
VALID = tomllib.loads((ROOT / "scenes" / "forest.toml").read_text())

scalars = st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                    st.booleans(), st.just(math.nan), st.just(-1), st.just(0), st.just(1e308))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)
KEYS = sorted({f.name for cls in SECTIONS.values() for f in dataclasses.fields(cls)} | {"stages", "keys", "typo"})
section_names = st.sampled_from(sorted(SECTIONS) + ["forrest", "x"])


def _run(data):
    try:
        scene_from_dict(data)
    except SceneError as exc:
        assert str(exc)  # a message, and it names something
    # any other exception escapes and fails the test


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(section_names, st.one_of(values, st.dictionaries(st.sampled_from(KEYS), values, max_size=4),
                                                st.lists(st.dictionaries(st.sampled_from(KEYS), values, max_size=3), max_size=3)),
                       max_size=4))
def test_random_scenes_never_raise_anything_but_scene_error(data):
    _run(data)


def _leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(d, list) and d and all(isinstance(x, dict) for x in d):
        for i, v in enumerate(d):
            yield from _leaves(v, path + (i,))
    else:
        yield path


LEAF_PATHS = list(_leaves(VALID))


def dotted(path) -> str:
    """("wind", 0, "stages", 1, "split_age") -> "wind[0].stages[1].split_age"."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


# Checks that involve two keys name the other one: a bad value may be reported there.
RELATED = {
    "time.fps": ("noise.f_max", "lattice.k_link"), "time.substeps": ("noise.f_max", "lattice.k_link"),
    "lattice.k_tether": ("lattice.k_link",), "noise.f_min": ("noise.f_max",), "noise.rate": ("noise.f_max",),
    "lattice.voxel_size": ("wind[0].radius",), "forest.area": ("forest.count",), "forest.min_spacing": ("forest.count",),
}


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(LEAF_PATHS), values)
@example(("time", "fps"), 1e308)  # found by this test: fps x substeps overflowed to inf, dt to 0
@example(("forest", "count"), 1e308)
def test_one_bad_value_in_the_default_scene_is_named(path, value):
    """The message names the key that holds the bad value (its full path, with indices), or the
    other key of a check that involves two."""
    data = copy.deepcopy(VALID)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    try:
        scene_from_dict(data)
    except SceneError as exc:
        key = dotted(path)
        names = (key,) + RELATED.get(key, ()) + tuple(r.replace("[0]", f"[{path[1]}]") for r in RELATED.get(key, ()))
        if key.startswith("wind[") and ".stages[" in key:  # split_age must stay below the parent's lifetime
            stage = int(key.split(".stages[")[1].split("]")[0])
            names += (f"{key.split('.stages[')[0]}.stages[{stage + 1}].split_age",)
        assert any(n in str(exc) for n in names), (key, str(exc))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200) | st.text(max_size=200))
def test_random_files_give_scene_errors(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8", "surrogatepass"))
    try:
        load_scene(path)
    except SceneError as exc:
        assert str(path) in str(exc)
