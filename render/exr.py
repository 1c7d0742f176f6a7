"""EXR output (OpenEXR 3.x Python binding): channels named as Nuke and Blender read them, written
atomically (a temporary file in the same folder, fsync, rename: a killed render leaves the old
frame or the new one, never half of one)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from clsway.atomic import atomic_output
from clsway.errors import ExrError, PatternError

COMPRESSIONS = ("zip", "zips", "piz", "none", "dwaa", "dwab", "zstd")


def frame_path(pattern: str, frame: int) -> Path:
    """``out/forest.####.exr`` (or ``%04d``) with the frame number, padded to the width of the #s."""
    if "%" in pattern:
        try:
            return Path(pattern % frame)
        except (TypeError, ValueError) as exc:
            raise PatternError(f"output pattern {pattern!r}: {exc}") from None
    runs = re.findall(r"#+", pattern)
    if len(runs) != 1:
        raise PatternError(f"output pattern {pattern!r} needs one run of # (e.g. out/forest.####.exr) for the frame number")
    return Path(pattern.replace(runs[0], f"{frame:0{len(runs[0])}d}"))


def existing_frames(pattern: str) -> list[int]:
    """Frame numbers of the files that exist for a pattern: one listing of its folder (a run of
    # in the file name), else a check per candidate number (printf patterns)."""
    path = Path(pattern)
    runs = re.findall(r"#+", path.name)
    if len(runs) != 1 or "#" in str(path.parent):
        return [f for f in range(0, 100000) if frame_path(pattern, f).is_file()]
    head, tail = path.name.split(runs[0])
    found = re.compile(re.escape(head) + r"(\d+)" + re.escape(tail) + "$")
    listed = path.parent.iterdir() if path.parent.is_dir() else []
    frames = {int(m.group(1)) for p in listed if (m := found.match(p.name))}
    return sorted(f for f in frames if frame_path(pattern, f).is_file())  # same padding as written


def write_exr(path, channels: dict[str, np.ndarray], attributes: dict, compression: str = "zip") -> None:
    """Write ``channels`` ((H, W) arrays; float16 -> half, float32 -> float) and header
    ``attributes`` (int, float, str, (4,4) float32 matrix) to ``path`` atomically."""
    import OpenEXR
    path = Path(path)
    codes = {"zip": OpenEXR.ZIP_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION,
             "none": OpenEXR.NO_COMPRESSION, "dwaa": OpenEXR.DWAA_COMPRESSION, "dwab": OpenEXR.DWAB_COMPRESSION,
             "zstd": getattr(OpenEXR, "ZSTD_COMPRESSION", OpenEXR.ZIP_COMPRESSION)}
    header = {"compression": codes[compression], "type": OpenEXR.scanlineimage, **attributes}
    try:
        with atomic_output(path, ".tmp.exr") as tmp:
            with OpenEXR.File(header, {k: np.ascontiguousarray(v) for k, v in channels.items()}) as f:
                f.write(tmp)
    except (OSError, RuntimeError) as exc:
        raise ExrError(f"{path}: cannot write: {getattr(exc, 'strerror', None) or exc}") from None


def read_exr(path) -> tuple[dict[str, np.ndarray], dict]:
    """(channels, header) of an EXR written by :func:`write_exr`."""
    import OpenEXR
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            return {k: v.pixels for k, v in f.channels().items()}, dict(f.header())
    except Exception as exc:  # the binding raises plain RuntimeError/ValueError on bad files
        raise ExrError(f"{path}: unreadable EXR: {exc}") from None


def is_complete(path) -> bool:
    """True when ``path`` is a readable EXR (``--skip-existing`` keeps it)."""
    if not Path(path).is_file():
        return False
    try:
        read_exr(path)
    except ExrError:
        return False
    return True
