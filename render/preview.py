"""Previews for artists: tone-mapped PNGs of rendered EXRs and an MP4 of a sequence, optionally
with the wind drawn over them: each path as a cyan line and the wind particles as dots coloured
by stage (stage 1 blue, 2 orange, 3 green, then red), like the paper's Figs. 11 and 14.

The overlay projects with the ``worldToNDC`` matrix stored in each EXR, so it lines up with the
pixels whatever camera rendered them.
"""
from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from clsway.atomic import atomic_output, atomic_write_bytes
from clsway.errors import ExrError, InputError, OutputError

from .camera import project
from .exr import existing_frames, frame_path, read_exr

STAGE_COLOURS = np.array([[0.2, 0.55, 1.0], [1.0, 0.6, 0.1], [0.3, 0.9, 0.3], [0.95, 0.2, 0.2]])
PATH_COLOUR = np.array([0.2, 1.0, 1.0])


def with_haze(rgba: np.ndarray, depth: np.ndarray, sky: np.ndarray, distance: float) -> np.ndarray:
    """Aerial perspective from the EXR's own layers (the comp recipe in docs/method.md): what is
    seen at depth Z keeps exp(-Z / distance) of its light and takes the rest from the sky layer
    (the horizon's sky below the horizon); pixels only partly covered fade by their alpha."""
    if distance <= 0:
        return rgba
    keep = np.exp(-np.asarray(depth, np.float64) / distance)[..., None]
    out = rgba.astype(np.float64).copy()
    out[..., :3] = out[..., :3] * keep + sky * (1.0 - keep) * out[..., 3:4]
    return out


def tonemap(rgba: np.ndarray, exposure: float = 0.0, sky=None) -> np.ndarray:
    """Linear RGBA -> sRGB float (H, W, 3) in [0, 1]; ``sky`` (H, W, 3) linear radiance is
    composited behind alpha."""
    rgb = rgba[..., :3].astype(np.float64) * 2.0 ** exposure
    if rgba.shape[-1] > 3 and sky is not None:
        rgb = rgb + (1.0 - rgba[..., 3:4]) * sky * 2.0 ** exposure
    rgb = rgb / (1.0 + 0.15 * rgb)  # a gentle shoulder: sun-lit highlights keep colour
    rgb = np.clip(rgb, 0.0, 1.0)
    return np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * rgb ** (1 / 2.4) - 0.055)


def _splat(image: np.ndarray, xy: np.ndarray, colour, radius: int = 1, opacity: float = 0.8) -> None:
    h, w = image.shape[:2]
    xi, yi = np.floor(xy[:, 0]).astype(int), np.floor(xy[:, 1]).astype(int)
    colour = np.broadcast_to(np.asarray(colour, float), (len(xy), 3))
    for dy in range(-radius + 1, radius):
        for dx in range(-radius + 1, radius):
            x, y = xi + dx, yi + dy
            ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            image[y[ok], x[ok]] = (1 - opacity) * image[y[ok], x[ok]] + opacity * colour[ok]


def overlay_wind(image: np.ndarray, world_to_ndc, paths, wind_positions=None, wind_stage=None) -> np.ndarray:
    """Draw paths (WindPath list) and wind particles onto an sRGB float image (in place; returned)."""
    h, w = image.shape[:2]
    if wind_positions is not None and len(wind_positions):
        xy, front = project(wind_positions, world_to_ndc, w, h)
        stage = np.clip(np.asarray(wind_stage) - 1, 0, len(STAGE_COLOURS) - 1)
        _splat(image, xy[front], STAGE_COLOURS[stage[front]], radius=1, opacity=0.7)
    for path in paths:
        s = np.linspace(0.0, path.length, max(int(path.length * 20), 2))
        xy, front = project(path.position(s), world_to_ndc, w, h)
        _splat(image, xy[front], PATH_COLOUR, radius=2, opacity=1.0)
    return image


def to_bytes(image: np.ndarray) -> np.ndarray:
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)


def write_png(path, image: np.ndarray) -> None:
    """8-bit RGB PNG (zlib; no imaging library needed), written atomically."""
    rgb = to_bytes(image)
    h, w = rgb.shape[:2]
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + \
        chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    try:
        atomic_write_bytes(Path(path), data)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None


def preview_frame(exr_path, exposure: float = 0.0, paths=(), wind_positions=None, wind_stage=None,
                  haze_distance: float = 0.0) -> np.ndarray:
    """sRGB float image (H, W, 3) of one rendered EXR (its denoised layer when it has one) over
    its sky layer (when it has one), faded
    by distance (``haze_distance`` > 0 and a Z layer), with the wind drawn over it on request."""
    channels, header = read_exr(exr_path)
    try:
        rgba = np.stack([channels[c] for c in "RGBA"], -1).astype(np.float32)
    except KeyError:
        raise ExrError(f"{exr_path}: no R, G, B, A channels: not a clsway render") from None
    if all(f"denoised.{c}" in channels for c in "RGB"):
        rgba[..., :3] = np.stack([channels[f"denoised.{c}"] for c in "RGB"], -1)
    sky = None
    if all(f"sky.{c}" in channels for c in "RGB"):
        sky = np.stack([channels[f"sky.{c}"] for c in "RGB"], -1).astype(np.float64)
        if "Z" in channels:
            rgba = with_haze(rgba, channels["Z"], sky, haze_distance)
    image = tonemap(rgba, exposure, sky)
    if paths or wind_positions is not None:
        m = header.get("worldToNDC")
        if m is None:
            raise ExrError(f"{exr_path}: no worldToNDC matrix in the header: cannot place the wind")
        overlay_wind(image, m, paths, wind_positions, wind_stage)
    return image


# x264's constant rate factor: at 10 (imageio-ffmpeg's quality 8) the 16-spp noise took 21.6 MB for
# 10 s of 640x360 (wind_corridor), at 22 it takes 7.0 MB and reads the same.
MP4_CRF = 22


def write_mp4(path, images, fps: float) -> None:
    """H.264 MP4 of sRGB float images (even sizes: a trailing odd row/column is dropped),
    written atomically."""
    import imageio_ffmpeg
    try:
        _write_mp4(imageio_ffmpeg, path, images, fps)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None


def _write_mp4(imageio_ffmpeg, path, images, fps: float) -> None:
    with atomic_output(path, ".mp4") as tmp:
        writer = None
        try:
            for image in images:
                rgb = to_bytes(image)
                rgb = rgb[: rgb.shape[0] // 2 * 2, : rgb.shape[1] // 2 * 2]
                if writer is None:
                    writer = imageio_ffmpeg.write_frames(tmp, (rgb.shape[1], rgb.shape[0]), fps=fps, codec="libx264",
                                                         pix_fmt_out="yuv420p", macro_block_size=2, quality=None,
                                                         output_params=["-crf", str(MP4_CRF)],
                                                         ffmpeg_log_level="error")
                    writer.send(None)
                writer.send(np.ascontiguousarray(rgb))
        finally:
            if writer is not None:
                writer.close()


def preview_sequence(scene, exr_pattern: str, cache=None, frames=None, png_pattern: str | None = None,
                     mp4_path: str | None = None, show_wind: bool = False, exposure: float = 0.0) -> list[int]:
    """What ``clsway preview`` does: tone-map the EXRs of ``exr_pattern`` (default: every frame
    that exists) to PNGs and/or an MP4, with the wind drawn from ``cache`` (a folder or Cache) on
    request. Returns the frames previewed. Raises InputError for bad input (patterns, nothing to
    write, --wind without a cache), ExrError/CacheError/OutputError for files."""
    from clsway.cache import Cache, open_cache
    from clsway.path import WindPath
    frame_path(exr_pattern, 0)  # bad patterns fail before anything is read
    if png_pattern:
        frame_path(png_pattern, 0)
    if not png_pattern and not mp4_path:
        raise InputError("preview: give --png PATTERN and/or --mp4 FILE")
    if show_wind and cache is None:
        raise InputError("preview: --wind needs --cache (the wind particles live in the frame cache)")
    frame_list = list(frames) if frames else existing_frames(exr_pattern)
    if not frame_list:
        raise ExrError(f"preview: no EXR matches {exr_pattern}")
    if show_wind and not isinstance(cache, Cache):
        cache = open_cache(cache)
    paths = [WindPath(w.points, w.kind) for w in scene.wind] if show_wind else []

    def images():
        for f in frame_list:
            frame = cache.frame(f) if show_wind else None
            image = preview_frame(frame_path(exr_pattern, f), exposure, paths,
                                  frame.wind_positions if frame is not None else None,
                                  frame.wind_stage if frame is not None else None,
                                  haze_distance=scene.render.haze_distance)
            if png_pattern:
                write_png(frame_path(png_pattern, f), image)
            yield image

    if mp4_path:
        write_mp4(mp4_path, images(), scene.time.fps)
    else:
        for _ in images():
            pass
    return frame_list
