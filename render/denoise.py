"""Optional CPU denoising of the beauty with Intel Open Image Denoise (``pyoidn``, the
``clsway[denoise]`` extra), guided by the albedo and normal passes the AOV integrator renders
anyway. The raw beauty stays the EXR's ``R G B``; the denoised one is a layer beside it, so that
light groups still add up to the beauty and comp chooses."""
from __future__ import annotations

import numpy as np

from clsway.errors import RenderSetupError


def check_available() -> None:
    try:
        import pyoidn  # noqa: F401
    except ImportError:
        raise RenderSetupError("render.denoise: needs Intel Open Image Denoise: pip install 'clsway[denoise]' "
                               "(or pyoidn), or set render.denoise = false") from None


def denoise(rgb: np.ndarray, aov: dict) -> np.ndarray:
    """(H, W, 3) float32 denoised linear RGB of ``rgb`` (premultiplied, scene-linear: HDR mode),
    from the AOV pass's albedo and normals (means over its samples, so not noise-free: OIDN
    prefilters them)."""
    import pyoidn
    cov = aov["coverage"]
    safe = np.where(cov > 0, cov, 1.0)
    albedo = np.stack([aov[f"albedo.{k}"] for k in "rgb"], -1) / safe[..., None]
    normal = np.stack([aov[f"n.{k}"] for k in "xyz"], -1)
    normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    return pyoidn.denoise(np.ascontiguousarray(np.maximum(rgb, 0.0), np.float32),
                          np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32),
                          np.ascontiguousarray(normal, np.float32), hdr=True, quality="high")
