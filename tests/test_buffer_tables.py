"""The "Buffers" table that opens every kernels/*.cl restates clsway/model.py's declarations for
the reader of the kernel; here each row is checked against them, so that the two cannot drift:
the name is a declared field (or its X_next / X_prev buffer), the dtype is its dtype, the shape
has its rank and sizes (a letter of the table stands for one dimension throughout its file), and
a unit the row states, in parentheses, is the field's unit, which a row must state wherever the
field has one."""
import importlib
import re
from pathlib import Path

import numpy as np
import pytest

from clsway.fields import Field
from clsway.model import Model, Params, State

KERNELS = Path(__file__).resolve().parent.parent / "kernels"
DTYPES = {"float32": np.float32, "int32": np.int32, "uint32": np.uint32, "uint8": np.uint8}
# Buffers that no model field stands behind: the stage binds its own arrays to them (the noise
# bank's per-element arrays, the health check's array, the build's placement, the bench's, the
# renderer's leaves).
UNBOUND = {"bench.cl": {"bench_src", "bench_dst", "bench_fma_out"},
           "foliage.cl": set(importlib.import_module("clsway.stages.foliage").LAUNCH_ARGS["foliage_place"]),
           "forest.cl": {"place_tree", "tree_place_start", "tree_template_place_start", "template_place_pos", "place_pos"},
           "noise.cl": {"noise_key", "noise_tree"},
           "watchdog.cl": {"watch_value"}}
# Dimensions that are another one's size where their stage is on (else 0), which a table writes
# with that one's letter.
SAME_LETTER = {"contact_bones": "bones", "contact_leaf_vertices": "leaf_vertices",
               "contact_branch_vertices": "branch_vertices", "gust_template_particles": "template_particles"}
ENTRY = re.compile(r"([a-z_][A-Za-z0-9_/]*(?:, [a-z_][A-Za-z0-9_/]*)*)\s+\(([^)]*)\)\s+(" + "|".join(DTYPES) + r")\b;?")
ROW = re.compile(r"^ \*   (?=[a-z_])")
CONTINUATION = re.compile(r"^ \*\s{4,}(?=\S)")


def fields() -> dict[str, Field]:
    declared = {**Model.FIELDS, **State.FIELDS}
    for name, f in list(declared.items()):
        if f.double:
            declared[name + "_next"] = f
        if f.keep_previous:
            declared[name + "_prev"] = f
    return declared


def units() -> set[str]:
    declared = {f.unit for f in fields().values()} | {meta["unit"] for meta in Params.declared().values()}
    return {u for u in declared if u}


def table(path: Path) -> list[dict]:
    """The rows of a kernel's Buffers table: names, shape tokens, dtype, the description (its
    continuation lines joined) and the line it starts on."""
    lines = path.read_text().split("*/", 1)[0].splitlines()
    start = next((k for k, line in enumerate(lines) if line.startswith(" * Buffers")), None)
    if start is None:
        return []
    while not lines[start].endswith(":"):  # the legend of the shapes' letters
        start += 1
    rows = []
    for number, line in enumerate(lines[start + 1:], start + 2):
        if ROW.match(line) and ENTRY.search(line):
            text = line[ROW.match(line).end():]
            entries = list(ENTRY.finditer(text))
            for k, m in enumerate(entries):
                end = entries[k + 1].start() if k + 1 < len(entries) else len(text)
                rows.append({"names": expand(m.group(1)), "shape": [s.strip() for s in m.group(2).split(",") if s.strip()],
                             "dtype": m.group(3), "text": text[m.end():end].strip(" ;"), "line": number})
        elif rows and CONTINUATION.match(line):
            rows[-1]["text"] += " " + line[CONTINUATION.match(line).end():].strip()
        else:
            break
    return rows


def expand(names: str) -> list[str]:
    """'a, b' -> a, b; 'bone_rest_head/tail' -> bone_rest_head, bone_rest_tail."""
    out = []
    for name in names.split(", "):
        first, *others = name.split("/")
        stem = first.rsplit("_", 1)[0]
        out += [first] + [f"{stem}_{other}" for other in others]
    return out


def stated_units(text: str, count: int, known: set[str]) -> list[str] | None:
    """The units a row states for its `count` names, in its first parenthesised group that opens
    with a unit: one a name ("(m, m/s)"), or one for all ("(m, template frame)"), or the whole
    group where a field's unit is a list itself ("m, m/s" of cell_wind); None where it states none."""
    for group in outer_groups(text):
        items = [item.strip() for item in re.split(r"[,;:]", group)]
        if items[0] not in known:
            continue
        if count > 1 and len(items) >= count and all(i in known for i in items[:count]):
            return items[:count]
        if group in known:
            return [group] * count
        return items[:1] * count
    return None


def outer_groups(text: str) -> list[str]:
    """The text inside each outermost pair of parentheses."""
    groups, depth, start = [], 0, 0
    for k, c in enumerate(text):
        if c == "(":
            depth += 1
            if depth == 1:
                start = k + 1
        elif c == ")" and depth:
            depth -= 1
            if depth == 0:
                groups.append(text[start:k])
    return groups


def check(path: Path, declared: dict[str, Field], known: set[str]) -> list[str]:
    problems, letters = [], {}
    for row in table(path):
        where = f"{path.name}:{row['line']}"
        row_units = stated_units(row["text"], len(row["names"]), known)
        for k, name in enumerate(row["names"]):
            f = declared.get(name)
            if f is None:
                if name not in UNBOUND.get(path.name, set()):
                    problems.append(f"{where}: {name} is no field of clsway/model.py")
                continue
            if DTYPES[row["dtype"]] is not f.dtype:
                problems.append(f"{where}: {name} is {row['dtype']}, declared {np.dtype(f.dtype).name}")
            if len(row["shape"]) != len(f.shape):
                problems.append(f"{where}: {name} has shape ({','.join(row['shape'])}), declared {f.shape}")
            else:
                for token, dim in zip(row["shape"], f.shape):
                    if isinstance(dim, int):
                        if token != str(dim):
                            problems.append(f"{where}: {name} has {token} where {dim} is declared")
                    elif letters.setdefault(token, SAME_LETTER.get(dim, dim)) != SAME_LETTER.get(dim, dim):
                        problems.append(f"{where}: {name}'s {token} stands for {dim} here, for {letters[token]} above")
            unit = None if row_units is None else row_units[k]
            if unit != (f.unit or None):
                problems.append(f"{where}: {name} is in {unit or 'no unit'}, declared {f.unit or 'without one'}")
    taken = {}
    for token, dim in letters.items():
        if taken.setdefault(dim, token) != token:
            problems.append(f"{path.name}: {dim} is both {taken[dim]} and {token}")
    return problems


KERNEL_FILES = sorted(KERNELS.glob("*.cl"))


@pytest.mark.parametrize("path", KERNEL_FILES, ids=[p.name for p in KERNEL_FILES])
def test_buffer_table_restates_the_model(path):
    assert check(path, fields(), units()) == []


def test_every_kernel_has_a_table_the_parser_reads():
    """A table the parser misses would pass unread."""
    for path in KERNEL_FILES:
        assert len(table(path)) >= 3, path.name


def test_a_wrong_unit_is_caught(tmp_path):
    """The check itself: one unit changed in one table fails it."""
    planted = tmp_path / "branches.cl"
    source = (KERNELS / "branches.cl").read_text()
    assert "tip_pos, tip_vel           (B,3)    float32  in/out: effector state (m, m/s)" in source
    planted.write_text(source.replace("effector state (m, m/s)", "effector state (m, m/s^2)"))
    line = row_line(planted, "tip_vel")
    assert check(planted, fields(), units()) == [f"branches.cl:{line}: tip_vel is in m/s^2, declared m/s"]


def row_line(path: Path, name: str) -> int:
    return next(row["line"] for row in table(path) if name in row["names"])
