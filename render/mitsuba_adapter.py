"""The one module that touches Mitsuba 3 (its Python API changes between releases; tested with
3.9.1 and drjit 1.5.0).

Scene structure, chosen for the per-frame BVH rebuild (every parameter update rebuilds Mitsuba's
whole Embree BVH; there is no refit): every tree deforms on its own, so nothing that moves can be
instanced. The forest is two flat meshes, all leaves and all bark, whose vertex positions are
written in place each frame; the ground, sun and sky never change; the camera moves through its
parameters (no rebuild). Update cost is then one BVH build over the forest's triangles.

Light is Mitsuba's physical ``sunsky`` (Hosek-Wilkie sky and sun, one emitter, so the sky's
colour, the sun's and the shadows agree). Its radiance is physical and small; the exposure
(``render.exposure``, or metered: an 18% grey ground lit by this sun and sky renders 0.18) scales
the emitter itself, so the beauty, the sky layer and the path tracer's noise all see one scale.

Two integrators render the same scene: ``path`` for the beauty pass, and the small Python
integrator of :mod:`.mitsuba_aov` for the AOVs. The film's reconstruction filter is a box, so
that the one-sample ID pass gives whole tree indices. This module and :mod:`.mitsuba_aov` are
the only ones that import Mitsuba.
"""
from __future__ import annotations

import glob
import importlib
import math
import os
import re
import sys
import time

import numpy as np

from clsway.errors import RenderSetupError

LLVM_SEARCH = [
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.{v}*", "/usr/lib/x86_64-linux-gnu/libLLVM-{v}.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.{v}*", "/usr/lib/aarch64-linux-gnu/libLLVM-{v}.so*",
    "/usr/lib/llvm-{v}/lib/libLLVM*.so*", "/usr/lib64/libLLVM.so.{v}*", "/usr/lib64/libLLVM-{v}.so*",
    "/opt/homebrew/opt/llvm@{v}/lib/libLLVM*.dylib", "/usr/local/opt/llvm@{v}/lib/libLLVM*.dylib",
]
GROUND_HALF_SIZE = 2000.0  # m: the ground plane runs 4 km on a side, centred on the origin
REC709_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Mitsuba's RGB is linear Rec.709 / sRGB primaries, D65
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)  # red, green, blue, white (x, y)
LLVM_VERSIONS = (21, 20, 19, 18, 17, 16)  # drjit 1.5 crashes on Debian's LLVM 15 ("Cannot select fminimum")


def find_libllvm() -> str | None:
    """A libLLVM that drjit's LLVM backend works with (>= 16), or None."""
    for v in LLVM_VERSIONS:
        for pattern in LLVM_SEARCH:
            hits = sorted(glob.glob(pattern.format(v=v)))
            if hits:
                return hits[0]
    return None


def _llvm_version(path: str) -> int | None:
    m = re.search(r"(?:libLLVM(?:\.so\.|-)|llvm[-@])(\d+)", path)
    return int(m.group(1)) if m else None


def choose_variant(requested: str | None = None) -> tuple[str, str]:
    """The Mitsuba variant to use and why: cuda where present, else llvm with a working libLLVM,
    else scalar. Must run before Mitsuba or drjit is imported (drjit reads DRJIT_LIBLLVM_PATH once)."""
    requested = requested or os.environ.get("CLSWAY_MITSUBA_VARIANT") or None
    user_llvm = os.environ.get("DRJIT_LIBLLVM_PATH")
    llvm = user_llvm if user_llvm and os.path.exists(user_llvm) else find_libllvm()
    llvm_ok = llvm is not None and (user_llvm == llvm or (_llvm_version(llvm) or 0) >= 16)
    if llvm_ok and not user_llvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm
    import drjit as dr
    import mitsuba as mi
    available = set(mi.variants())
    if requested:
        if requested not in available:
            raise RenderSetupError(f"Mitsuba variant {requested!r} is not in this build (have: {', '.join(sorted(available))})")
        if requested.startswith("llvm") and not llvm_ok:
            raise RenderSetupError(f"Mitsuba variant {requested!r} needs libLLVM >= 16 (found: {llvm or 'none'}); "
                                   "install libllvm19 or set DRJIT_LIBLLVM_PATH")
        return requested, "requested"
    if "cuda_ad_rgb" in available and dr.has_backend(dr.JitBackend.CUDA):
        return "cuda_ad_rgb", "a CUDA device is present"
    if "llvm_ad_rgb" in available and llvm_ok and dr.has_backend(dr.JitBackend.LLVM):
        return "llvm_ad_rgb", f"no CUDA device; libLLVM at {llvm}"
    why = (f"libLLVM {_llvm_version(llvm)} at {llvm} is too old" if llvm else "no libLLVM >= 16 found") + \
        " (apt-get install libllvm19, or set DRJIT_LIBLLVM_PATH); the scalar variant is much slower"
    return "scalar_rgb", why


def leaf_bsdf(spec, coloured: bool) -> dict:
    """The leaves' BSDF (a Mitsuba dict): thin and translucent; with render.underside_mix, a
    lighter, greyer, rougher underside on the mesh's back (every leaf's front faces the sky at
    rest, render/foliage.py), so that a leaf turned over by a gust reads. Mitsuba 3.9.1's
    `twosided` takes two BSDFs, the first for the front, and keeps their transmission only with its
    undocumented `allow_transmission`. ``coloured``: the base colour from the mesh's vertex_color."""
    colour = {"type": "mesh_attribute", "name": "vertex_color"} if coloured else {"type": "rgb", "value": list(spec.leaf_color)}
    thin = lambda base, roughness: {"type": "principledthin", "base_color": base, "diff_trans": float(spec.leaf_translucency),
                                    "roughness": roughness, "spec_tint": 0.0}
    if spec.underside_mix <= 0:
        return thin(colour, 0.55)
    back = {"type": "blendbsdf", "weight": float(spec.underside_mix), "bsdf_0": thin(colour, 0.75),
            "bsdf_1": thin({"type": "rgb", "value": list(spec.underside_color)}, 0.8)}
    return {"type": "twosided", "allow_transmission": True, "front": thin(colour, 0.55), "back": back}


class MitsubaForest:
    """``MitsubaForest(topology, render_spec, width, height, variant)``; per frame
    ``set_frame(leaves, branch, leaf_wind, branch_wind, pose, near)``, then
    ``beauty(spp, seed)`` and ``aovs(spp, seed)``."""

    def __init__(self, topology, spec, width: int, height: int, variant: str, foliage, leaf_colour=None, ground=None,
                 bark=None):
        """``leaf_colour``: (rendered leaf vertices, 3) linear RGB, or None for ``spec.leaf_color``;
        ``ground``: look.GroundTextures, or None for a flat ``spec.ground_color``; ``bark``: an
        albedo image (look.bark_texture, tiled by look.BARK_TILE over topology.bark_uv), or None
        for a flat ``spec.bark_color``."""
        import drjit as dr
        import mitsuba as mi
        mi.set_variant(variant)
        self.mi, self.dr, self.variant = mi, dr, variant
        self._embree = embree_log(mi)
        self.width, self.height, self.spec = int(width), int(height), spec
        self.foliage = foliage
        self.scalar = variant.startswith("scalar")
        from . import mitsuba_aov
        if mitsuba_aov.VARIANT != variant:  # its plugin class belongs to the variant it was imported under
            mitsuba_aov = importlib.reload(mitsuba_aov)
        self.aov_channels = mitsuba_aov.AOV_CHANNELS
        self.id_channels = mitsuba_aov.ID_CHANNELS
        self.exposure, self.exposure_metered = (float(spec.exposure), False) if spec.exposure is not None else \
            (self.metered_exposure(), True)
        leaf_tree = foliage.replicate(topology.leaf_vertex_tree.astype(np.float32) + 1)
        leaf_triangles = foliage.triangles(topology.leaf_triangles)
        self.leaf_mesh = self._mesh("leaves", foliage.positions(topology.leaf_rest_positions), leaf_triangles,
                                    self._leaf_bsdf(leaf_colour is not None), leaf_tree, leaf_colour)
        from clsway.topology import bark_uv
        self.bark_mesh = self._mesh("bark", topology.branch_rest_positions, topology.branch_triangles, self._bark_bsdf(bark),
                                    topology.branch_vertex_tree.astype(np.float32) + 1,
                                    texcoords=None if bark is None else bark_uv(topology.branch_rest_positions.astype(np.float64),
                                                                                topology.branch_vertex_tree.astype(np.int64),
                                                                                topology.tree_count))
        self.scene = mi.load_dict(self._scene_dict(ground))
        self.params = mi.traverse(self.scene)
        self.path = mi.load_dict({"type": "path", "max_depth": int(spec.max_depth), "rr_depth": int(spec.rr_depth),
                                 "hide_emitters": True})
        sun = self.towards_sun()
        self.aov = mi.load_dict({"type": "clsway_aov", "sun_x": sun[0], "sun_y": sun[1], "sun_z": sun[2]})
        self.ids = mi.load_dict({"type": "clsway_ids"})
        self._id_sensors = {}
        self.triangles = len(topology.branch_triangles) + len(leaf_triangles)
        self.build_bvh_seconds = self._embree.take()

    # construction -------------------------------------------------------------------------
    def _array(self, values, kind):
        """A Mitsuba buffer of ``values``: the JIT variants map a C-contiguous float32 or uint32
        array without copying it (Mitsuba 3.9.1 with drjit 1.5), so only another dtype or layout
        is converted (on the paper forest the copies cost 7.9 s over the build and a frame)."""
        mi, dr = self.mi, self.dr
        values = np.ascontiguousarray(values, np.float32 if kind == "f" else np.uint32).ravel()
        if self.scalar:
            return dr.scalar.ArrayXf(values) if kind == "f" else dr.scalar.ArrayXu(values)
        return mi.Float(values) if kind == "f" else mi.UInt32(values)

    def _mesh(self, name, positions, triangles, bsdf, tree, colour=None, texcoords=None):
        """A mesh built at one triangle and grown to its size through its parameters: Mitsuba
        3.9.1's ``add_attribute`` copies value by value (0.4 us a value: 145 s for the paper
        forest's leaf attributes), a parameter update moves whole buffers (0.13 s for 9 M
        values), and ``parameters_changed`` takes the vertex and face counts from the buffers. The
        scalar variant's parameters refuse a buffer of another size, so it takes the slow way."""
        mi = self.mi
        props = mi.Properties()
        props["bsdf"] = bsdf
        n = len(positions)
        attributes = {"vertex_tree": (1, tree), "vertex_wind": (1, np.zeros(n, np.float32)),
                      "vertex_part": (1, np.full(n, 1.0 if name == "leaves" else 0.0, np.float32)),
                      "vertex_next": (3, positions),   # this surface point next frame
                      "vertex_prev": (3, positions)}   # and the frame before
        if colour is not None:
            attributes["vertex_color"] = (3, colour)
        if self.scalar:  # its parameters refuse a buffer of another size: the slow way
            mesh = mi.Mesh(name, n, len(triangles), props=props, has_vertex_normals=False,
                           has_vertex_texcoords=texcoords is not None)
            for key, (dims, values) in attributes.items():
                mesh.add_attribute(key, dims, self._array(values, "f"))
            attributes = {}
        else:
            mesh = mi.Mesh(name, 3, 1, props=props, has_vertex_normals=False, has_vertex_texcoords=texcoords is not None)
            for key, (dims, _) in attributes.items():
                mesh.add_attribute(key, dims, self._array(np.zeros(3 * dims, np.float32), "f"))
        p = mi.traverse(mesh)
        p["vertex_positions"] = self._array(positions, "f")
        p["faces"] = self._array(triangles, "u")
        if texcoords is not None:
            p["vertex_texcoords"] = self._array(texcoords, "f")
        for key, (_, values) in attributes.items():
            p[key] = self._array(values, "f")
        p.update()
        if mesh.vertex_count() != n or mesh.face_count() != len(triangles):
            raise RenderSetupError(f"Mitsuba {mi.__version__}: a mesh grown through its parameters kept "
                                   f"{mesh.vertex_count()} vertices and {mesh.face_count()} faces")
        return mesh

    def _leaf_bsdf(self, coloured: bool):
        return self.mi.load_dict(leaf_bsdf(self.spec, coloured))

    def _bark_bsdf(self, bark):
        from .look import BARK_TILE
        reflectance = {"type": "rgb", "value": list(self.spec.bark_color)} if bark is None else \
            {"type": "bitmap", "bitmap": self.mi.Bitmap(bark), "raw": False, "filter_type": "bilinear", "wrap_mode": "repeat",
             "to_uv": self.mi.ScalarTransform4f().scale([1.0 / BARK_TILE[0], 1.0 / BARK_TILE[1], 1.0])}
        return self.mi.load_dict({"type": "twosided", "material": {"type": "diffuse", "reflectance": reflectance}})

    def towards_sun(self) -> list[float]:
        el, az = math.radians(self.spec.sun_elevation), math.radians(self.spec.sun_azimuth)
        return [math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)]

    def _sunsky(self, scale: float) -> dict:
        s = self.spec
        towards_sun = self.towards_sun()
        albedo = float(np.clip(np.mean(s.ground_color), 0.0, 1.0))
        # sunsky's sky is Z-up: its to_world turns it Y-up; sun_direction is in world space
        return {"type": "sunsky", "sun_direction": towards_sun, "turbidity": float(s.turbidity),
                "albedo": albedo, "sun_scale": float(s.sun_scale) * scale, "sky_scale": float(s.sky_scale) * scale,
                "to_world": self.mi.ScalarTransform4f().rotate([1, 0, 0], -90)}

    def metered_exposure(self) -> float:
        """EV at which an 18% grey Lambertian ground lit by this sun and sky renders 0.18: its
        radiance is 0.18 E / pi, E the irradiance at the ground, read here from a white plane seen
        from above (direct light only, 16 pixels x 256 samples: the estimate's spread is well
        under 1%)."""
        mi = self.mi
        T = mi.ScalarTransform4f
        meter = mi.load_dict({
            "type": "scene", "sky": self._sunsky(1.0),
            "plane": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(100.0),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}}},
            "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 1, 0], target=[0, 0, 0], up=[0, 0, 1]).scale(0.1),
                       "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 256}}})
        rgb = np.array(mi.render(meter, integrator=mi.load_dict({"type": "path", "max_depth": 2}), seed=0),
                       np.float64).reshape(-1, 3).mean(0)
        white = float(rgb @ REC709_LUMINANCE)
        if not white > 0:
            raise RenderSetupError("render: the sun and sky give no light at the ground (sun_scale and sky_scale 0?): "
                                   "set render.exposure")
        return math.log2(1.0 / white)

    def _ground_bsdf(self, ground) -> dict:
        s = self.spec
        if ground is None:
            return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(s.ground_color)}}
        mi = self.mi

        def texture(image, tile, raw):
            repeats = 2.0 * GROUND_HALF_SIZE / tile  # the rectangle's uv run 0-1 over its whole side
            return {"type": "bitmap", "bitmap": mi.Bitmap(image), "raw": raw, "filter_type": "bilinear",
                    "wrap_mode": "repeat", "to_uv": mi.ScalarTransform4f().scale([repeats, repeats, 1.0])}

        layer = lambda albedo, rough, tile: {"type": "principled", "base_color": texture(albedo, tile, False),
                                             "roughness": texture(rough, tile, True), "specular": 0.3}
        return {"type": "blendbsdf", "weight": texture(ground.dry_mask, ground.mask_tile, True),
                "bsdf_0": layer(ground.grass_albedo, ground.grass_roughness, ground.grass_tile),
                "bsdf_1": layer(ground.soil_albedo, ground.soil_roughness, ground.soil_tile)}

    def _scene_dict(self, ground):
        mi = self.mi
        T = mi.ScalarTransform4f
        return {
            "type": "scene",
            "sensor": {"type": "perspective", "fov": 40.0, "fov_axis": "x", "near_clip": 0.05, "far_clip": 20000.0,
                       "to_world": T().look_at(origin=[0, 5, 30], target=[0, 5, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": self.width, "height": self.height,
                                "pixel_format": "rgba", "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 1}},
            "sky": self._sunsky(2.0 ** self.exposure),
            "ground": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(GROUND_HALF_SIZE),
                       "bsdf": self._ground_bsdf(ground)},
            "leaves": self.leaf_mesh, "bark": self.bark_mesh,
        }

    # per frame -----------------------------------------------------------------------------
    def set_frame(self, leaves, branch, leaf_wind, branch_wind, pose, near=None) -> dict:
        """One frame's geometry: ``leaves`` (rendered leaf vertices, 3) float32 from
        Foliage.placed and ``branch`` (bark vertices, 3); ``near``: {"next": (leaves, branch),
        "prev": ...} for motion vectors, either missing (that pass stands still). The LLVM and
        CUDA variants read float32 arrays in place: leave them unchanged while this frame renders.
        Returns its seconds: ``handover`` (the buffers to Mitsuba) and ``bvh`` (the update that
        follows: Embree's whole rebuild, with the meshes' bounding boxes; Mitsuba 3.9.1 logs its
        "Embree ready" time for the first build only)."""
        p, mi = self.params, self.mi
        started = time.perf_counter()
        leaves_f, bark_f = self._array(leaves, "f"), self._array(branch, "f")
        p["leaves.vertex_positions"] = leaves_f
        p["bark.vertex_positions"] = bark_f
        for when in ("next", "prev"):
            other = (near or {}).get(when)
            p[f"leaves.vertex_{when}"] = leaves_f if other is None else self._array(other[0], "f")
            p[f"bark.vertex_{when}"] = bark_f if other is None else self._array(other[1], "f")
        p["leaves.vertex_wind"] = self._array(self.foliage.replicate(leaf_wind), "f")
        p["bark.vertex_wind"] = self._array(branch_wind, "f")
        p["sensor.to_world"] = mi.ScalarTransform4f().look_at(origin=[float(x) for x in pose.position],
                                                              target=[float(x) for x in pose.target], up=[0, 1, 0])
        p["sensor.x_fov"] = float(pose.fov)
        self.dr.eval()
        self.dr.sync_thread()
        handed = time.perf_counter()
        p.update()
        self.dr.eval()
        self.dr.sync_thread()
        return {"handover": handed - started, "bvh": time.perf_counter() - handed}

    def beauty(self, spp: int, seed: int, light: str = "all") -> np.ndarray:
        """(H, W, 4) float32 linear RGBA (alpha: 0 where only sky is seen), lit by ``light``:
        ``all``, or the light group ``sun`` or ``sky`` alone (the emitter's other half at 0;
        the two groups add up to ``all``)."""
        p = self.params
        scale = 2.0 ** self.exposure
        sun, sky = {"all": (1, 1), "sun": (1, 0), "sky": (0, 1)}[light]
        if (p["sky.sun_scale"], p["sky.sky_scale"]) != (sun * self.spec.sun_scale * scale, sky * self.spec.sky_scale * scale):
            p["sky.sun_scale"] = float(sun * self.spec.sun_scale * scale)
            p["sky.sky_scale"] = float(sky * self.spec.sky_scale * scale)
            p.update()
        img = self.mi.render(self.scene, integrator=self.path, spp=int(spp), seed=int(seed))
        return np.array(img, dtype=np.float32).reshape(self.height, self.width, -1)[..., :4]

    def id_samples(self, side: int, seed: int) -> dict[str, np.ndarray]:
        """(side^2, H, W) float32 per ID channel (mitsuba_aov.ID_CHANNELS): side x side samples a
        pixel, each unfiltered and stratified in its pixel, from one render on a film of side^2
        pixels a pixel (Mitsuba's film keeps no per-sample values; this keeps the call count at one)."""
        mi = self.mi
        sensor = self._id_sensors.get(side)
        if sensor is None:
            sensor = self._id_sensors[side] = mi.load_dict({
                "type": "perspective", "fov": 40.0, "fov_axis": "x", "near_clip": 0.05, "far_clip": 20000.0,
                "film": {"type": "hdrfilm", "width": self.width * side, "height": self.height * side,
                         "pixel_format": "rgba", "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 1}})
        main = self.params
        p = mi.traverse(sensor)
        p["to_world"] = main["sensor.to_world"]
        p["x_fov"] = main["sensor.x_fov"]
        p.update()
        img = np.array(mi.render(self.scene, sensor=sensor, integrator=self.ids, spp=1, seed=int(seed)), dtype=np.float32)
        img = img.reshape(self.height, side, self.width, side, -1)
        first = img.shape[-1] - len(self.id_channels)
        return {name: img[..., first + k].transpose(1, 3, 0, 2).reshape(side * side, self.height, self.width)
                for k, name in enumerate(self.id_channels)}

    def aovs(self, spp: int, seed: int) -> dict[str, np.ndarray]:
        """Raw AOV channels (H, W) float32, as pixel means over ``spp`` samples (mitsuba_aov.AOV_CHANNELS)."""
        img = np.array(self.mi.render(self.scene, integrator=self.aov, spp=int(spp), seed=int(seed)), dtype=np.float32)
        img = img.reshape(self.height, self.width, -1)
        first = img.shape[2] - len(self.aov_channels)
        return {name: img[..., first + k] for k, name in enumerate(self.aov_channels)}


EMBREE_READY = re.compile(r"Embree ready\.\s*\(took ([0-9.]+)\s*(ns|us|ms|s|m|h|d)\)")
TIME_UNITS = {"ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}
_embree_log = None


def embree_log(mi):
    """The process's one log reader, installed on first use: Mitsuba states its first BVH build's
    time ("Embree ready. (took 3.86s)") at its Info level only, so the logger is raised to Info
    and this appender takes the place of Mitsuba's console appender, summing those figures
    (``take()``: the seconds since the last call) and passing warnings and errors on to stderr."""
    global _embree_log
    if _embree_log is None:
        class EmbreeLog(mi.Appender):
            def __init__(self):
                super().__init__()
                self.seconds = 0.0

            def append(self, level, text):
                m = EMBREE_READY.search(text)
                if m:
                    self.seconds += float(m.group(1)) * TIME_UNITS[m.group(2)]
                elif level >= mi.LogLevel.Warn:
                    print(text, file=sys.stderr, flush=True)

            def log_progress(self, *args):
                pass

            def take(self) -> float:
                seconds, self.seconds = self.seconds, 0.0
                return seconds

        logger = mi.logger()
        logger.clear_appenders()
        _embree_log = EmbreeLog()
        logger.add_appender(_embree_log)
        logger.set_log_level(mi.LogLevel.Info)
    return _embree_log


def versions() -> str:
    import drjit as dr
    import mitsuba as mi
    return f"Mitsuba {mi.__version__}, drjit {dr.__version__}"
