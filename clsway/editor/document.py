"""The scene file the editor edits: read with tomlkit, so that writing it back keeps every comment,
the order of the keys and their formatting; only the keys the user changed are touched (an
untouched load-and-save is byte-identical). Edits are checked by the scene loader itself before
anything is written, and a save is refused when the file changed on disk since it was read."""
from __future__ import annotations

import copy
import dataclasses
import hashlib
from pathlib import Path

import tomlkit
from tomlkit.items import AoT, Table

from ..atomic import atomic_write_bytes
from ..errors import SceneError
from ..scene import WindSpec, WindStageSpec, scene_from_dict, section_reference

WIND_KEYS = tuple(f.name for f in dataclasses.fields(WindSpec) if f.name != "stages")
STAGE_KEYS = tuple(f.name for f in dataclasses.fields(WindStageSpec))


class StaleFile(Exception):
    """The file changed on disk since it was read: saving would lose those changes."""


def digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _plain(value):
    """A JSON/TOML value: tuples to lists, NumPy and tomlkit numbers to Python's, integral floats
    of points kept as written."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return int(value)
    return float(value)


def _point_value(x: float):
    """A coordinate as the file should show it: millimetres, whole metres as integers."""
    x = round(float(x), 3)
    return int(x) if x == int(x) else x


class SceneDocument:
    """``SceneDocument(path)``: the scene file ``path`` and its winds as plain dicts."""

    def __init__(self, path):
        self.path = Path(path)
        self.reload()

    def reload(self) -> None:
        self.data = self.path.read_bytes()
        self.digest = digest(self.data)
        self.doc = tomlkit.parse(self.data.decode("utf-8"))

    # the winds as the page edits them ---------------------------------------------------------
    def winds(self) -> list[dict]:
        """Every wind with every key (the file's values, else the defaults), stages included."""
        scene = scene_from_dict(self.doc.unwrap(), source=self.path)
        return [{**wind_dict(w), "source": i} for i, w in enumerate(scene.wind)]

    def scene_with(self, winds: list[dict]):
        """The scene as it would load with ``winds`` in place of the file's: raises SceneError with
        the loader's own message (file, key, problem)."""
        try:
            doc = self._edited(winds)
            return scene_from_dict(doc.unwrap(), source=self.path)
        except SceneError:
            raise
        except (TypeError, ValueError, AttributeError) as exc:  # a value of the wrong shape from the page
            raise SceneError.at(str(self.path), ("wind",), str(exc)) from None

    def _edited(self, winds: list[dict]):
        doc = copy.deepcopy(self.doc)
        written = self.winds_as_written(doc)
        check_curves(winds, written, self.path)
        apply_winds(doc, winds, written)
        return doc

    def changed_on_disk(self) -> bool:
        return digest(self.path.read_bytes()) != self.digest

    @staticmethod
    def winds_as_written(doc) -> list[dict]:
        """The keys each ``[[wind]]`` table of ``doc`` writes (not the defaults), plain."""
        aot = doc.get("wind")
        if aot is None:
            return []
        return [_plain_table(t) for t in aot]

    def save(self, winds: list[dict], loaded_digest: str) -> str:
        """Write ``winds`` into the file if it is still the one loaded (``loaded_digest``), only
        the changed keys, atomically; returns the new digest. Raises StaleFile (nothing written)
        when the file changed on disk, SceneError when the loader refuses the edit."""
        now = self.path.read_bytes()
        if digest(now) != loaded_digest:
            raise StaleFile(f"{self.path} changed on disk since it was loaded; reload it (your edits stay in the page) "
                            "or save elsewhere")
        if digest(now) != self.digest:
            self.reload()
        self.scene_with(winds)  # the loader's own check, before anything is written
        doc = self._edited(winds)
        data = tomlkit.dumps(doc).encode("utf-8")
        if digest(self.path.read_bytes()) != loaded_digest:  # again: the loader's check may have taken seconds
            raise StaleFile(f"{self.path} changed on disk while the edit was checked; reload it (your edits stay in "
                            "the page) or save elsewhere")
        if data != now:
            atomic_write_bytes(self.path, data)
        self.data, self.digest, self.doc = data, digest(data), doc
        return self.digest


def check_curves(winds: list[dict], written: list[dict], path: Path) -> None:
    """The page may keep or clear a wind's ``curve`` and ``prim``, never name others: the editor
    reads only the curve files the scene itself names (a client never names a file)."""
    named = {(w.get("curve"), w.get("prim", "")) for w in written if w.get("curve")}
    for i, w in enumerate(winds):
        if not isinstance(w, dict):
            raise SceneError.at(str(path), ("wind", i), "must be a table")
        curve, prim = w.get("curve") or "", w.get("prim") or ""
        if curve and (curve, prim) not in named:
            raise SceneError.at(str(path), ("wind", i, "curve"), f"{curve!r} (prim {prim!r}) is not a curve this scene names; "
                                "the editor keeps or bakes the scene's own curve files, it opens no other")
        if prim and not curve:
            raise SceneError.at(str(path), ("wind", i, "prim"), "a prim without a curve file")


def wind_dict(spec: WindSpec) -> dict:
    out = {k: _plain(getattr(spec, k)) for k in WIND_KEYS}
    out["stages"] = [{k: _plain(getattr(s, k)) for k in STAGE_KEYS} for s in spec.stages]
    return out


def _plain_table(table) -> dict:
    out = {}
    for k, v in table.items():
        if k == "stages":
            out[k] = [_plain_table(s) for s in v]
        else:
            out[k] = _plain(v.unwrap() if hasattr(v, "unwrap") else v)
    return out


def _defaults(cls) -> dict:
    return {k: ref["default"] for k, ref in section_reference(cls).items() if ref["type"] != "tables"}


def _set_keys(table: Table, new: dict, written: dict, defaults: dict, keys) -> None:
    """Write into ``table`` the keys of ``new`` that differ from what the table holds (``written``,
    or the default where it holds nothing); remove none the user did not change."""
    for k in keys:
        if k not in new:
            continue
        value = _plain(new[k])
        before = written.get(k, defaults.get(k))
        if value == before:
            continue
        if value is None or (value == "" and defaults.get(k) == ""):  # back to unset: the key goes
            if k in table:
                del table[k]
            continue
        if k == "points":
            array = tomlkit.array()
            for p in value:
                array.append([_point_value(x) for x in p])
            table[k] = array
        else:
            table[k] = value


def _sources(winds: list[dict], tables: int) -> set[int]:
    """The file's tables the page's winds came from (``source``: the index ``winds()`` gave; new
    paths have none and follow the kept ones); without any ``source``, the first len(winds)."""
    sources = [w.get("source") for w in winds]
    if all(s is None for s in sources):
        return set(range(min(len(winds), tables)))
    given = [s for s in sources if s is not None]
    if any(not isinstance(s, int) or isinstance(s, bool) or not 0 <= s < tables for s in given) \
            or given != sorted(set(given)) or sources[:len(given)] != given:
        raise SceneError(f"wind: sources {sources}: each must be one of the file's {tables} winds, in order, "
                         "new paths after them", ("wind",))
    return set(given)


def apply_winds(doc, winds: list[dict], written: list[dict]) -> None:
    """Make ``doc``'s ``[[wind]]`` tables say ``winds``: changed keys rewritten in place (their
    comments kept), removed winds' tables deleted (``source``), new winds and stages added at the end."""
    wind_defaults, stage_defaults = _defaults(WindSpec), _defaults(WindStageSpec)
    if "wind" not in doc:
        if not winds:
            return
        doc.append("wind", tomlkit.aot())
    aot: AoT = doc["wind"]
    kept = _sources(winds, len(aot))
    for i in reversed(range(len(aot))):
        if i not in kept:
            del aot[i]  # a removed path: its table and the comments inside it go
    written[:] = [written[i] for i in sorted(kept)]
    for i, new in enumerate(winds):
        if i == len(aot):
            aot.append(tomlkit.table())
            written.append({})
        table, before = aot[i], written[i]
        # a path read from a curve file keeps its points there (the page shows them locked); baking
        # it clears `curve`, and then its points are written
        keys = [k for k in WIND_KEYS if k not in ("points", "kind")] if new.get("curve") else WIND_KEYS
        if new.get("curve") and not before.get("curve") and "points" in table:
            del table["points"]  # a table that gains a curve: its points would contradict it
        _set_keys(table, new, before, wind_defaults, keys)
        if "stages" in new:
            stages = [dict(s) for s in new["stages"]]
            old_stages = before.get("stages")
            if old_stages is None:
                if stages != [ {**stage_defaults, **s} for s in wind_dict(WindSpec()).get("stages", [])]:
                    table["stages"] = tomlkit.aot()
                    for s in stages:
                        t = tomlkit.table()
                        _set_keys(t, s, {}, stage_defaults, STAGE_KEYS)
                        table["stages"].append(t)
                continue
            stage_aot = table["stages"]
            while len(stage_aot) > len(stages):
                stage_aot.body.pop()
            for k, s in enumerate(stages):
                if k == len(stage_aot):
                    stage_aot.append(tomlkit.table())
                    old_stages.append({})
                _set_keys(stage_aot[k], s, old_stages[k], stage_defaults, STAGE_KEYS)
