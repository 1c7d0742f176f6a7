"""The layers stay apart: configuration imports no device code, pyopencl and Mitsuba each have one
home, the render package only re-exports, and the code cites the method document, not issues."""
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
