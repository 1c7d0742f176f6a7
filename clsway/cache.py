"""The frame cache: a folder that ``clsway simulate`` writes and the renderer reads.

Layout (format 4)::

    DIR/manifest.json                       format, version, scene hash, tile count, trees, rates
    DIR/tiles/K-of-N/manifest.json          tile K's trees (whole-forest indices), their element
                                            counts, the device it ran on, the frames it wrote
    DIR/tiles/K-of-N/topology.npz           its trees' static topology, written once
    DIR/tiles/K-of-N/frames/frame.0001.npz  leaf/branch positions as int16 offsets from rest + a
                                            quantum per tree, stats, [voxel_positions], [wind
                                            particles], [sparse per-particle wind force]
    DIR/tiles/K-of-N/checkpoints/           its newest checkpoint (clsway.jobs)

A run without tiles is tile 1-of-1. Each tile's files are written by that tile's process alone,
so tiles on different machines never rewrite each other's files; the top manifest is written by
whichever comes first, with the same bytes from every tile. :class:`Cache` reads the tiles as one
forest, in the whole forest's order: what the renderer and the USD export read, unchanged.

Every file is written atomically (a temporary file in the same folder, fsync, rename), so a
killed run leaves either the old file or the new one, never half of one.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from . import __version__
from .atomic import atomic_write_bytes
from .errors import CacheError
from .tiles import WHOLE, TileSpec
from .topology import Frame, Topology
from .indexing import start_offsets

FORMAT = "clsway-cache"
# 2: wind arrays in frames, vertex particles in the topology; 3: encoded positions; 4: tiles, a
# quantum per tree
FORMAT_VERSION = 4
RECENT_FRAMES = 3  # decoded frames a Cache keeps: one and its two neighbours
QUANTUM_STEPS = 32767  # int16 offsets: the largest offset of a tree's array and frame maps to +-32767
TILES = "tiles"
ENTITIES = ("leaf_vertex", "branch_vertex", "particle")


def encode_positions(positions: np.ndarray, rest: np.ndarray, tree_start: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Positions as int16 offsets from the rest pose and a quantum (m) per tree (``tree_start``:
    (T+1,) first row of each tree; None: one tree): 6 bytes a vertex instead of 12; the error is
    at most half a quantum (the tree's max offset / 65534: 15 um for offsets up to 1 m), plus
    float32 rounding of the sum. Per tree, so that a tile of trees encodes them as the whole
    forest does (and a still tree keeps its precision beside a swaying one)."""
    offset = positions.astype(np.float64) - rest
    if tree_start is None:
        tree_start = np.array([0, len(offset)])
    size = np.abs(offset).max(axis=1) if len(offset) else np.zeros(0)
    starts = np.asarray(tree_start[:-1])
    counts = np.diff(tree_start)
    largest = np.zeros(len(counts))
    filled = counts > 0
    if len(size):
        largest[filled] = np.maximum.reduceat(size, starts[filled])
    quantum = np.where(largest > 0, largest / QUANTUM_STEPS, 1.0)
    per_row = np.repeat(quantum, counts)
    return np.rint(offset / per_row[:, None]).astype(np.int16), quantum.astype(np.float64)


def decode_positions(q: np.ndarray, quantum, rest: np.ndarray, tree_start: np.ndarray | None = None) -> np.ndarray:
    quantum = np.atleast_1d(np.asarray(quantum, np.float64))
    per_row = np.repeat(quantum, np.diff(tree_start)) if tree_start is not None else np.broadcast_to(quantum[0], len(q))
    return (rest.astype(np.float64) + q.astype(np.float64) * per_row[:, None]).astype(np.float32)


def npz_bytes(arrays: dict) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def frame_name(index: int) -> str:
    return f"frame.{index:04d}.npz"


def tile_dir(directory, tile: TileSpec) -> Path:
    """The folder of ``tile``'s files in the cache ``directory``."""
    return Path(directory) / TILES / tile.folder


def tree_starts(vertex_tree: np.ndarray, trees: np.ndarray) -> np.ndarray:
    """(T+1,) first row of each of ``trees`` (ascending) in rows grouped by tree in that order."""
    return np.append(np.searchsorted(vertex_tree, trees, "left"), len(vertex_tree)).astype(np.int64)


class CacheWriter:
    """Writes one tile's frames (the whole forest's, without tiles) into the cache ``directory``;
    refuses a folder holding another scene's cache, or one cut into another number of tiles."""

    def __init__(self, directory, scene_hash: str, scene_name: str, info: dict | None = None,
                 tile: TileSpec = WHOLE):
        """``info``: the scene's counts and rates for a new top manifest (the same from every tile)."""
        self.dir = Path(directory)
        self.tile = tile
        self.tile_dir = tile_dir(self.dir, tile)
        self.scene_hash = scene_hash
        top = self.dir / "manifest.json"
        if top.exists():
            old = _read_manifest(self.dir)
            if old.get("scene_hash") != scene_hash:
                raise CacheError(f"{top}: this cache was written for scene hash {old.get('scene_hash')} "
                                 f"({old.get('scene_name')!r}), not {scene_hash} ({scene_name!r}); write to a new folder")
            if old.get("tiles") != tile.count:
                raise CacheError(f"{top}: this cache is cut into {old.get('tiles')} tiles, not {tile.count}; "
                                 "write to a new folder (a tile's frames differ in no bit, but its files do)")
        else:
            self._write(top, _json_bytes({"format": FORMAT, "version": FORMAT_VERSION, "clsway": __version__,
                                          "scene_hash": scene_hash, "scene_name": scene_name, "tiles": tile.count,
                                          "encoding": "positions: int16 offsets from the rest pose x a quantum per tree (m)",
                                          **(info or {})}))
        self.manifest_path = self.tile_dir / "manifest.json"
        if self.manifest_path.exists():
            self.manifest = _read_json(self.manifest_path, "tile manifest")
        else:
            self.manifest = {"tile": tile.index, "tiles": tile.count, "frames": []}

    def write_topology(self, topology: Topology, info: dict | None = None) -> None:
        """The tile's topology, once; ``info``: the tile's counts (``tree_particles``: voxel
        particles of each of its trees, for the merged view of the voxel arrays; ``device``)."""
        self._rest = {"leaf": topology.leaf_rest_positions, "branch": topology.branch_rest_positions}
        trees = np.asarray(topology.tree_index)
        self._tree_start = {"leaf": tree_starts(topology.leaf_vertex_tree, trees),
                            "branch": tree_starts(topology.branch_vertex_tree, trees)}
        for k, v in (info or {}).items():
            self.manifest.setdefault(k, v)
        self.manifest.setdefault("trees", trees.tolist())
        path = self.tile_dir / "topology.npz"
        if path.exists() and self.manifest.get("topology_written"):
            return
        self._write(path, npz_bytes(topology.arrays()))
        self.manifest["topology_written"] = True
        self._write_manifest()

    def write_frame(self, frame: Frame) -> None:
        """Positions go in as int16 offsets from the rest pose (see ``encode_positions``); the
        per-particle wind force only where it is not zero. Needs ``write_topology`` first."""
        arrays = {"stats": np.frombuffer(json.dumps(frame.stats).encode(), np.uint8)}
        for name in ("leaf", "branch"):
            arrays[f"{name}_offset"], arrays[f"{name}_quantum"] = encode_positions(
                getattr(frame, f"{name}_positions"), self._rest[name], self._tree_start[name])
        if frame.voxel_positions is not None:
            arrays["voxel_positions"] = frame.voxel_positions
        if frame.wind_positions is not None:  # for drawing: half floats (6 cm at 100 m), stage in a byte
            arrays["wind_positions"] = frame.wind_positions.astype(np.float16)
            arrays["wind_stage"] = frame.wind_stage.astype(np.uint8)
            arrays["wind_speed"] = frame.wind_speed.astype(np.float16)
        if frame.particle_wind_force is not None:
            force = frame.particle_wind_force
            hit = np.flatnonzero(force)
            arrays["wind_force_count"] = np.array(len(force), np.int64)
            arrays["wind_force_index"], arrays["wind_force_value"] = hit.astype(np.int32), force[hit].astype(np.float32)
        self._write(self.tile_dir / "frames" / frame_name(frame.index), npz_bytes(arrays))
        frames = set(self.manifest["frames"])
        frames.add(int(frame.index))
        self.manifest["frames"] = sorted(frames)
        self._write_manifest()

    def _write_manifest(self) -> None:
        self._write(self.manifest_path, _json_bytes(self.manifest))

    @staticmethod
    def _write(path: Path, data: bytes) -> None:
        try:
            atomic_write_bytes(path, data)
        except OSError as exc:
            raise CacheError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _json_bytes(data: dict) -> bytes:
    return (json.dumps(data, indent=1) + "\n").encode()


def _read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CacheError(f"{path}: unreadable {what}: {exc}") from None


def _read_manifest(directory: Path) -> dict:
    path = Path(directory) / "manifest.json"
    if not path.exists():
        raise CacheError(f"{path}: not a clsway cache (no manifest.json)")
    manifest = _read_json(path, "manifest")
    if manifest.get("format") != FORMAT:
        raise CacheError(f"{path}: not a clsway cache (format {manifest.get('format')!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise CacheError(f"{path}: cache format version {manifest.get('version')}, this clsway reads {FORMAT_VERSION}")
    return manifest


# How a frame's stats of several tiles merge: counts add up, maxima take the largest, seconds add
# up (the work done); the rest (the step, the wind's pool) is the same in every tile.
_STATS_SUM = ("contact_leaf_vertices", "contact_capsule_pairs", "wind_hit_particles", "seconds")
_STATS_MAX = ("max_speed_lattice", "max_speed_leaves", "wind_force_max")


def merge_stats(tile_stats: list[dict]) -> dict:
    out = dict(tile_stats[0])
    for key in out:
        values = [s[key] for s in tile_stats if key in s]
        if key in _STATS_SUM:
            out[key] = sum(values)
        elif key in _STATS_MAX:
            out[key] = max(values)
    if len(tile_stats) > 1:
        out["tiles"] = len(tile_stats)
    return out


class Cache:
    """A cache opened for reading: ``.topology``, ``.frames`` and ``.frame(i)``, of the whole
    forest in its own order, whatever tiles wrote it. ``.frames``: the frames every tile has;
    ``.tile_frames``: each tile's (what a farm's progress shows)."""

    def __init__(self, directory):
        self.dir = Path(directory)
        self.manifest = _read_manifest(self.dir)
        self.tiles = [TileSpec(k, int(self.manifest["tiles"])) for k in range(1, int(self.manifest["tiles"]) + 1)]
        self.tile_manifests: list[dict | None] = []
        for tile in self.tiles:
            path = tile_dir(self.dir, tile) / "manifest.json"
            self.tile_manifests.append(_read_json(path, "tile manifest") if path.exists() else None)
        self._recent: dict[int, Frame] = {}
        self._topology: Topology | None = None
        self._tile_topologies: list[Topology] = []
        self._dest: dict[str, list[np.ndarray] | None] = {}
        self._tile_starts: list[tuple[np.ndarray, np.ndarray]] = []

    @property
    def tile_frames(self) -> dict[str, list[int]]:
        return {str(t): list(m["frames"]) if m else [] for t, m in zip(self.tiles, self.tile_manifests)}

    @property
    def frames(self) -> list[int]:
        sets = [set(m["frames"]) if m else set() for m in self.tile_manifests]
        return sorted(set.intersection(*sets)) if sets else []

    @property
    def scene_hash(self) -> str:
        return self.manifest["scene_hash"]

    def _missing_tiles(self) -> list[str]:
        return [str(t) for t, m in zip(self.tiles, self.tile_manifests) if not (m and m.get("topology_written"))]

    @property
    def topology(self) -> Topology:
        """The whole forest's topology, the tiles' merged in tree order (loaded once)."""
        if self._topology is None:
            missing = self._missing_tiles()
            if missing:
                raise CacheError(f"{self.dir}: tile(s) {', '.join(missing)} of {len(self.tiles)} not simulated yet "
                                 f"(no {TILES}/K-of-N/topology.npz): run them first (clsway simulate --tile K/N)")
            for tile in self.tiles:
                path = tile_dir(self.dir, tile) / "topology.npz"
                try:
                    with np.load(path) as z:
                        top = Topology(**{k: z[k] for k in z.files})
                except (OSError, ValueError, TypeError) as exc:
                    raise CacheError(f"{path}: unreadable topology: {exc}") from None
                self._tile_topologies.append(top)
                self._tile_starts.append((tree_starts(top.leaf_vertex_tree, top.tree_index),
                                          tree_starts(top.branch_vertex_tree, top.tree_index)))
            self._topology = self._merge_topology()
        return self._topology

    def _merge_topology(self) -> Topology:
        tops = self._tile_topologies
        if len(tops) == 1:
            self._dest = {e: None for e in ENTITIES}
            return tops[0]
        trees = [np.asarray(t.tree_index, np.int64) for t in tops]
        total_trees = int(self.manifest["trees"])
        if not np.array_equal(np.sort(np.concatenate(trees)), np.arange(total_trees)):
            raise CacheError(f"{self.dir}: its {len(trees)} tiles do not hold each of the forest's {total_trees} trees "
                             "once (tiles of another clsway?): simulate into a new folder")
        # vertices per tree from the tiles' topologies; voxel particles (no topology array per
        # particle) from their manifests
        counts = {"leaf_vertex": [np.diff(leaf) for leaf, _ in self._tile_starts],
                  "branch_vertex": [np.diff(branch) for _, branch in self._tile_starts],
                  "particle": [np.asarray(m["tree_particles"]) for m in self.tile_manifests]}
        for entity, per_tile in counts.items():
            count = np.zeros(total_trees, np.int64)
            for t, c in zip(trees, per_tile):
                count[t] = c
            start = start_offsets(count, np.int64)
            # a tile's row r of tree g lands at g's start plus its place within g
            self._dest[entity] = [np.repeat(start[t] - start_offsets(c, np.int64)[:-1], c) + np.arange(c.sum())
                                  for t, c in zip(trees, per_tile)]
        lv, bv = self._dest["leaf_vertex"], self._dest["branch_vertex"]
        rows = lambda name, dest: _scatter([getattr(t, name) for t in tops], dest)

        def triangles(name: str, dest: list[np.ndarray], vertex_tree: np.ndarray) -> np.ndarray:
            tri = np.concatenate([d[getattr(t, name)] for d, t in zip(dest, tops)]).astype(np.int32)
            return tri[np.argsort(vertex_tree[tri[:, 0]], kind="stable")]  # in tree order, as one run writes them

        tree_dest = [np.asarray(t) for t in trees]
        leaf_tree, branch_tree = rows("leaf_vertex_tree", lv), rows("branch_vertex_tree", bv)
        return Topology(
            leaf_triangles=triangles("leaf_triangles", lv, leaf_tree),
            branch_triangles=triangles("branch_triangles", bv, branch_tree),
            leaf_rest_positions=rows("leaf_rest_positions", lv), branch_rest_positions=rows("branch_rest_positions", bv),
            leaf_vertex_tree=leaf_tree, branch_vertex_tree=branch_tree,
            leaf_vertex_leaf=rows("leaf_vertex_leaf", lv), leaf_vertex_particle=rows("leaf_vertex_particle", lv),
            leaf_vertex_petiole=rows("leaf_vertex_petiole", lv),
            branch_vertex_particle=rows("branch_vertex_particle", bv),
            tree_template=rows("tree_template", tree_dest), tree_transform=rows("tree_transform", tree_dest),
            tree_index=rows("tree_index", tree_dest))

    def frame(self, index: int) -> Frame:
        """Frame ``index``, decoded; the last few are kept (a renderer with motion vectors, or a USD
        export with velocities, reads each frame beside both neighbours). Treat it as read-only."""
        index = int(index)
        if index not in self._recent:
            self._recent[index] = self._read_frame(index)
            while len(self._recent) > RECENT_FRAMES:
                del self._recent[next(iter(self._recent))]  # the oldest read
        return self._recent[index]

    def _read_frame(self, index: int) -> Frame:
        self.topology  # noqa: B018 (loads the tiles' topologies and the merge's layout)
        parts = [self._read_tile_frame(k, index) for k in range(len(self.tiles))]
        if len(parts) == 1:
            return parts[0]
        first = parts[0]

        def merge(name: str, entity: str) -> np.ndarray | None:
            arrays = [getattr(p, name) for p in parts]
            return None if any(a is None for a in arrays) else _scatter(arrays, self._dest[entity])

        return Frame(index, merge("leaf_positions", "leaf_vertex"), merge("branch_positions", "branch_vertex"),
                     merge_stats([p.stats for p in parts]), merge("voxel_positions", "particle"),
                     wind_positions=first.wind_positions, wind_stage=first.wind_stage, wind_speed=first.wind_speed,
                     particle_wind_force=merge("particle_wind_force", "particle"))

    def _read_tile_frame(self, k: int, index: int) -> Frame:
        tile, top = self.tiles[k], self._tile_topologies[k]
        path = tile_dir(self.dir, tile) / "frames" / frame_name(index)
        leaf_start, branch_start = self._tile_starts[k]
        try:
            with np.load(path) as z:
                optional = {key: z[key] for key in ("voxel_positions",) if key in z.files}
                if "wind_positions" in z.files:
                    optional.update(wind_positions=z["wind_positions"].astype(np.float32),
                                    wind_stage=z["wind_stage"].astype(np.int32), wind_speed=z["wind_speed"].astype(np.float32))
                if "wind_force_index" in z.files:
                    force = np.zeros(int(z["wind_force_count"]), np.float32)
                    force[z["wind_force_index"]] = z["wind_force_value"]
                    optional["particle_wind_force"] = force
                leaf = decode_positions(z["leaf_offset"], z["leaf_quantum"], top.leaf_rest_positions, leaf_start)
                branch = decode_positions(z["branch_offset"], z["branch_quantum"], top.branch_rest_positions, branch_start)
                return Frame(int(index), leaf, branch, json.loads(z["stats"].tobytes().decode()), **optional)
        except FileNotFoundError:
            frames = self.tile_frames[str(tile)]
            where = f" in tile {tile}" if len(self.tiles) > 1 else ""
            raise CacheError(f"{path}: frame {index} is not in this cache{where} (frames: {_short(frames)})") from None
        except (OSError, ValueError, KeyError) as exc:
            raise CacheError(f"{path}: unreadable frame: {exc}") from None


def _scatter(parts: list[np.ndarray], dest: list[np.ndarray]) -> np.ndarray:
    """One array of the tiles' ``parts``, row r of part k at ``dest[k][r]``."""
    out = np.empty((sum(len(d) for d in dest),) + parts[0].shape[1:], parts[0].dtype)
    for d, part in zip(dest, parts):
        out[d] = part
    return out


def _short(frames: list[int]) -> str:
    return f"{frames[0]}-{frames[-1]} ({len(frames)})" if frames else "none"


def open_cache(directory) -> Cache:
    return Cache(directory)
