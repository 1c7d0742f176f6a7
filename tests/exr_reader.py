"""A small EXR reader written from the OpenEXR file layout document, independent of the OpenEXR
library the renderer writes with: scanline files, NONE/ZIPS/ZIP compression, HALF/FLOAT/UINT
channels, and the header attribute types clsway writes."""
from __future__ import annotations

import struct
import zlib

import numpy as np

MAGIC = 20000630
LINES = {0: 1, 2: 1, 3: 16}  # compression -> scanlines per chunk: NONE, ZIPS, ZIP
PIXEL = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}


def _attribute(kind: str, data: bytes):
    if kind == "int":
        return struct.unpack("<i", data)[0]
    if kind == "float":
        return struct.unpack("<f", data)[0]
    if kind == "string":
        return data.decode()
    if kind == "compression":
        return data[0]
    if kind == "lineOrder":
        return data[0]
    if kind == "box2i":
        return struct.unpack("<4i", data)
    if kind == "m44f":
        return np.frombuffer(data, "<f4").reshape(4, 4)
    if kind == "chromaticities":
        return ("chromaticities", struct.unpack("<8f", data))
    if kind == "chlist":
        out, i = [], 0
        while data[i] != 0:
            end = data.index(b"\0", i)
            name = data[i:end].decode()
            pixel_type, = struct.unpack("<i", data[end + 1:end + 5])
            out.append((name, pixel_type))
            i = end + 1 + 16
        return out
    return data


def read(path) -> tuple[dict, dict]:
    """(header attributes, channels {name: (H, W) array})."""
    raw = open(path, "rb").read()
    magic, version = struct.unpack("<ii", raw[:8])
    assert magic == MAGIC, f"{path}: not an EXR"
    assert version & 0x200 == 0, "tiled files are not supported here"
    header, i = {}, 8
    while raw[i] != 0:
        end = raw.index(b"\0", i)
        name = raw[i:end].decode()
        end2 = raw.index(b"\0", end + 1)
        kind = raw[end + 1:end2].decode()
        size, = struct.unpack("<i", raw[end2 + 1:end2 + 5])
        header[name] = _attribute(kind, raw[end2 + 5:end2 + 5 + size])
        i = end2 + 5 + size
    i += 1
    x0, y0, x1, y1 = header["dataWindow"]
    width, height = x1 - x0 + 1, y1 - y0 + 1
    lines = LINES[header["compression"]]
    chunks = (height + lines - 1) // lines
    offsets = struct.unpack(f"<{chunks}Q", raw[i:i + 8 * chunks])
    channels = sorted(header["channels"])
    out = {name: np.zeros((height, width), PIXEL[t]) for name, t in channels}
    for offset in offsets:
        y, size = struct.unpack("<ii", raw[offset:offset + 8])
        data = raw[offset + 8:offset + 8 + size]
        n = min(lines, y1 + 1 - y)
        expected = n * width * sum(PIXEL[t].itemsize for _, t in channels)
        if header["compression"] != 0 and size < expected:
            d = np.frombuffer(zlib.decompress(data), np.uint8).astype(np.int64)
            d[1:] -= 128
            t = (np.cumsum(d) & 0xFF).astype(np.uint8)  # undo the byte predictor
            half = (len(t) + 1) // 2
            data = np.empty(len(t), np.uint8)
            data[0::2], data[1::2] = t[:half], t[half:]  # undo the interleave
            data = data.tobytes()
        pos = 0
        for row in range(n):
            for name, kind in channels:
                nbytes = width * PIXEL[kind].itemsize
                out[name][y - y0 + row] = np.frombuffer(data[pos:pos + nbytes], PIXEL[kind])
                pos += nbytes
    return header, out
