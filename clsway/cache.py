"""The frame cache: a folder that ``clsway simulate`` writes and the renderer reads.

Layout::

    DIR/manifest.json         format, version, scene hash, counts, frames written
    DIR/topology.npz          static topology, written once
    DIR/frames/frame.0001.npz leaf/branch positions as int16 offsets from rest + quantum, stats,
                              [voxel_positions], [wind particles], [sparse per-particle wind force]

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
from .topology import Frame, Topology

FORMAT = "clsway-cache"
FORMAT_VERSION = 3  # 2: wind arrays in frames, vertex particles in the topology; 3: encoded positions
RECENT_FRAMES = 3  # decoded frames a Cache keeps: one and its two neighbours
QUANTUM_STEPS = 32767  # int16 offsets: the largest offset of an array and frame maps to +-32767


def encode_positions(positions: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions as int16 offsets from the rest pose and a per-array quantum (m): 6 bytes a
    vertex instead of 12; the error is at most half a quantum (max offset / 65534: 15 um for
    offsets up to 1 m), plus float32 rounding of the sum."""
    offset = positions.astype(np.float64) - rest
    largest = float(np.abs(offset).max(initial=0.0))
    quantum = largest / QUANTUM_STEPS if largest > 0 else 1.0
    return np.rint(offset / quantum).astype(np.int16), np.array(quantum, np.float64)


def decode_positions(q: np.ndarray, quantum, rest: np.ndarray) -> np.ndarray:
    return (rest.astype(np.float64) + q.astype(np.float64) * float(quantum)).astype(np.float32)


def npz_bytes(arrays: dict) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def frame_name(index: int) -> str:
    return f"frame.{index:04d}.npz"


class CacheWriter:
    """Writes one simulation's frames into ``directory``; refuses a folder holding another scene's cache."""

    def __init__(self, directory, scene_hash: str, scene_name: str, info: dict | None = None):
        """``info``: counts and rates for a new manifest (also accepted by ``write_topology``, so that
        a job can open the folder, see what is done, and only then build its simulation)."""
        self.dir = Path(directory)
        self.manifest_path = self.dir / "manifest.json"
        self.scene_hash = scene_hash
        if self.manifest_path.exists():
            old = _read_manifest(self.dir)
            if old.get("scene_hash") != scene_hash:
                raise CacheError(f"{self.manifest_path}: this cache was written for scene hash {old.get('scene_hash')} "
                                 f"({old.get('scene_name')!r}), not {scene_hash} ({scene_name!r}); write to a new folder")
            self.manifest = old
        else:
            self.manifest = {"format": FORMAT, "version": FORMAT_VERSION, "clsway": __version__,
                             "scene_hash": scene_hash, "scene_name": scene_name, "frames": [],
                             "encoding": "positions: int16 offsets from the rest pose x per-array quantum (m)", **(info or {})}

    def write_topology(self, topology: Topology, info: dict | None = None) -> None:
        self._rest = {"leaf": topology.leaf_rest_positions, "branch": topology.branch_rest_positions}
        for k, v in (info or {}).items():
            self.manifest.setdefault(k, v)
        path = self.dir / "topology.npz"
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
                getattr(frame, f"{name}_positions"), self._rest[name])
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
        self._write(self.dir / "frames" / frame_name(frame.index), npz_bytes(arrays))
        frames = set(self.manifest["frames"])
        frames.add(int(frame.index))
        self.manifest["frames"] = sorted(frames)
        self._write_manifest()

    def _write_manifest(self) -> None:
        self._write(self.manifest_path, (json.dumps(self.manifest, indent=1) + "\n").encode())

    @staticmethod
    def _write(path: Path, data: bytes) -> None:
        try:
            atomic_write_bytes(path, data)
        except OSError as exc:
            raise CacheError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _read_manifest(directory: Path) -> dict:
    path = Path(directory) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise CacheError(f"{path}: not a clsway cache (no manifest.json)") from None
    except (OSError, ValueError) as exc:
        raise CacheError(f"{path}: unreadable manifest: {exc}") from None
    if manifest.get("format") != FORMAT:
        raise CacheError(f"{path}: not a clsway cache (format {manifest.get('format')!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise CacheError(f"{path}: cache format version {manifest.get('version')}, this clsway reads {FORMAT_VERSION}")
    return manifest


class Cache:
    """A cache opened for reading: ``.topology``, ``.frames`` and ``.frame(i)``."""

    def __init__(self, directory):
        self.dir = Path(directory)
        self.manifest = _read_manifest(self.dir)
        self._recent: dict[int, Frame] = {}
        path = self.dir / "topology.npz"
        try:
            with np.load(path) as z:
                self.topology = Topology(**{k: z[k] for k in z.files})
        except (OSError, ValueError, TypeError) as exc:
            raise CacheError(f"{path}: unreadable topology: {exc}") from None

    @property
    def frames(self) -> list[int]:
        return list(self.manifest["frames"])

    @property
    def scene_hash(self) -> str:
        return self.manifest["scene_hash"]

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
        path = self.dir / "frames" / frame_name(int(index))
        try:
            with np.load(path) as z:
                top = self.topology
                optional = {k: z[k] for k in ("voxel_positions",) if k in z.files}
                if "wind_positions" in z.files:
                    optional.update(wind_positions=z["wind_positions"].astype(np.float32),
                                    wind_stage=z["wind_stage"].astype(np.int32), wind_speed=z["wind_speed"].astype(np.float32))
                if "wind_force_index" in z.files:
                    force = np.zeros(int(z["wind_force_count"]), np.float32)
                    force[z["wind_force_index"]] = z["wind_force_value"]
                    optional["particle_wind_force"] = force
                return Frame(int(index), decode_positions(z["leaf_offset"], z["leaf_quantum"], top.leaf_rest_positions),
                             decode_positions(z["branch_offset"], z["branch_quantum"], top.branch_rest_positions),
                             json.loads(z["stats"].tobytes().decode()), **optional)
        except FileNotFoundError:
            raise CacheError(f"{path}: frame {index} is not in this cache (frames: {_short(self.frames)})") from None
        except (OSError, ValueError, KeyError) as exc:
            raise CacheError(f"{path}: unreadable frame: {exc}") from None


def _short(frames: list[int]) -> str:
    return f"{frames[0]}-{frames[-1]} ({len(frames)})" if frames else "none"


def open_cache(directory) -> Cache:
    return Cache(directory)
