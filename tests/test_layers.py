"""The layers stay apart: each room of the source imports only the rooms below it (read from the
import graph at any depth), configuration imports no device code, pyopencl, Mitsuba and pxr each
have their homes, the render package only re-exports, and the code cites the method document, not
issues."""
import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SOURCES = sorted(list((ROOT / "clsway").rglob("*.py")) + list((ROOT / "render").rglob("*.py")))


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


# Every module of clsway/ and render/ (installed as clsway.render), by its name under clsway. A name
# ending in ".*" is a package's modules.
ROOMS = {
    # what every side reads: the scene, its wind paths (usd_curves.py: drawn as USD curves), the
    # camera (level of detail sees the shot through it), the trees' names in the outputs
    "shared": {"clsway", "errors", "atomic", "frames", "path", "scene", "usd_curves", "camera", "names"},
    "simulation": {"constants", "fields", "indexing", "kernel_source", "backend", "runtime", "model", "tiles",
                   "topology", "trees", "trees.*", "forest", "lattice", "lod", "build", "stages", "stages.*",
                   "reference", "reference.*", "sim"},
    "cache": {"cache"},   # the frames the jobs write and the renderer and the USD export read
    "plan": {"plan"},     # the scene in plan: the editor's view and the USD layout
    "render": {"render", "render.*"},
    "usd": {"usd"},
    "editor": {"editor", "editor.*"},
    "tools": {"bench", "measure"},   # `clsway bench` and the measurements the benches and tests share
    "jobs": {"jobs", "cluster", "farm"},
    "cli": {"cli", "__main__"},
}
MAY_IMPORT = {
    "shared": {"shared"},
    "simulation": {"shared", "simulation"},
    "cache": {"shared", "simulation"},
    "plan": {"shared", "simulation"},
    "render": {"shared", "simulation", "cache", "render"},
    "usd": {"shared", "simulation", "cache", "plan", "render"},   # --leaves rendered: the renderer's foliage
    "editor": {"shared", "simulation", "plan", "editor"},
    "tools": {"shared", "simulation"},
    "jobs": {"shared", "simulation", "cache", "render", "jobs"},   # the cluster's render tasks
    "cli": set(ROOMS),
}
# The NumPy twins of the kernels: what the device is tested against, so never the device's side.
TWINS = "reference.*"
DEVICE = {"runtime", "backend"}


def _module(path: Path) -> str:
    """The name under ``clsway`` of a source file ("clsway" for the package itself)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    parts = parts[:-1] if parts[-1] == "__init__" else parts
    parts = ("clsway", *parts) if parts[0] == "render" else parts   # installed as clsway.render
    return ".".join(parts[1:]) or "clsway"


MODULES = {_module(p): p for p in SOURCES}


def _project_imports(path: Path) -> set[str]:
    """The project modules ``path`` imports, at module level or inside functions, relative imports
    resolved against its package (as installed: render/ is clsway.render)."""
    return _resolved_imports(ast.parse(path.read_text()), _module(path), path.name == "__init__.py")


def _resolved_imports(tree: ast.AST, name: str, is_package: bool) -> set[str]:
    package = [] if name == "clsway" else name.split(".")
    if not is_package:
        package = package[:-1]
    out = set()

    def add(dotted: str, names=()):
        base = dotted.removeprefix("clsway").removeprefix(".") or "clsway"
        subs = {f"{base}.{n}" if base != "clsway" else n for n in names} & set(MODULES)
        out.update(subs or {base})

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "clsway":
                    add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            names = [a.name for a in node.names]
            if node.level:
                up = package[:len(package) - (node.level - 1)]
                add(".".join(["clsway", *up, *([node.module] if node.module else [])]), names)
            elif node.module.split(".")[0] == "clsway":
                add(node.module, names)
    return out


def _room(module: str) -> str:
    rooms = [room for room, members in ROOMS.items()
             if module in members or any(m.endswith(".*") and module.startswith(m[:-1]) for m in members)]
    assert len(rooms) == 1, f"{module}: in rooms {rooms}; give it one in ROOMS"
    return rooms[0]


def test_every_module_has_one_room():
    for module in MODULES:
        _room(module)


def test_each_room_imports_only_the_rooms_below_it():
    """The simulation never loads the renderer, the editor, the USD export, the jobs or the CLI;
    the renderer never loads the USD export; the USD export never loads the editor; ..."""
    crossings = sorted(f"{module} ({_room(module)}) imports {target} ({_room(target)})"
                       for module, path in MODULES.items() for target in _project_imports(path)
                       if _room(target) not in MAY_IMPORT[_room(module)])
    assert not crossings, "\n".join(crossings)


def test_the_twins_never_import_the_device():
    twins = [m for m in MODULES if m.startswith(TWINS[:-1])]
    assert twins
    assert sorted(f"{m} imports {t}" for m in twins for t in _project_imports(MODULES[m]) & DEVICE) == []


def test_the_graph_reads_imports_at_any_depth():
    """The graph the rules read sees imports inside functions, with relative ones resolved."""
    source = ("from . import lattice\n"
              "def late():\n"
              "    from ..render.camera import project\n"
              "    import clsway.usd\n"
              "    from clsway import __version__\n")
    assert _resolved_imports(ast.parse(source), "stages.noise", False) == {"stages.lattice", "render.camera", "usd",
                                                                           "clsway"}
    assert _resolved_imports(ast.parse("from .sequence import render_sequence"), "render", True) == {"render.sequence"}


def test_render_imports_the_package_absolutely():
    """render/ sits outside clsway/ on disk: ``from ..errors`` resolves only once it is installed
    as clsway.render, and a tool that reads the tree (a type checker, go-to-definition) cannot
    follow it."""
    parents = [f"{p.relative_to(ROOT)}:{n.lineno}" for p in SOURCES if p.parts[len(ROOT.parts)] == "render"
               for n in ast.walk(ast.parse(p.read_text())) if isinstance(n, ast.ImportFrom) and n.level > 1]
    assert parents == []


def test_pxr_is_imported_by_the_usd_modules_only():
    users = [p.relative_to(ROOT).as_posix() for p in SOURCES if "pxr" in _imports(p)]
    assert users == ["clsway/usd.py", "clsway/usd_curves.py"]


def test_configuration_imports_no_device_code():
    code = ("import sys, clsway, clsway.scene, clsway.cli, clsway.render, clsway.model, clsway.path; "
            "clsway.Scene().validate(); "
            "bad = [m for m in ('pyopencl', 'mitsuba', 'drjit') if m in sys.modules]; assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr


def test_pyopencl_is_imported_by_the_runtime_only():
    users = [p.relative_to(ROOT).as_posix() for p in SOURCES if "pyopencl" in _imports(p)]
    assert users == ["clsway/runtime.py"]


def test_mitsuba_is_imported_by_the_adapter_only():
    users = [p.relative_to(ROOT).as_posix() for p in SOURCES if _imports(p) & {"mitsuba", "drjit"}]
    assert users == ["render/mitsuba_adapter.py", "render/mitsuba_aov.py"]


def test_render_package_only_re_exports():
    tree = ast.parse((ROOT / "render" / "__init__.py").read_text())
    for node in tree.body:
        is_doc = isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
        is_all = isinstance(node, ast.Assign) and [t.id for t in node.targets] == ["__all__"]
        assert is_doc or is_all or isinstance(node, (ast.Import, ast.ImportFrom)), ast.dump(node)[:80]


def test_files_are_written_atomically_in_one_place():
    users = [p.relative_to(ROOT).as_posix() for p in SOURCES if "mkstemp" in p.read_text()]
    assert users == ["clsway/atomic.py"]


def test_code_cites_the_method_not_issues_or_tags():
    """Docstrings and comments point to docs/method.md; issue numbers and tags do not belong there."""
    pattern = re.compile(r"\bissues?\s*#?\d+|\[beyond\]|\bSPEC\b|SPEC\.md|\(#\d+\)")
    kernels = sorted((ROOT / "kernels").glob("*.c*")) + [ROOT / "kernels" / "common.h"]
    offenders = [f"{p.relative_to(ROOT)}:{i + 1}: {line.strip()}" for p in SOURCES + kernels + sorted((ROOT / "bench").glob("*"))
                 for i, line in enumerate(p.read_text().splitlines()) if pattern.search(line)]
    assert offenders == []
    assert (ROOT / "docs" / "method.md").is_file()
