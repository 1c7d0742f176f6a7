"""The AOV integrator: coverage, hit distance, shading normal, diffuse albedo, the forest's
mesh attributes ``vertex_tree``, ``vertex_wind`` and ``vertex_part`` (1 on leaves: the
Cryptomatte material), the sky behind the pixel (``sky``), whether the ground is seen and
whether the forest hides the sun from it (``ground``, ``shadow``), and for motion vectors the hit point with
where the same surface point is in the next and the previous frame (the meshes' ``vertex_next``
and ``vertex_prev``: same topology every frame, so the hit's barycentrics carry over; anything
without them, the ground, stands still), from the first hit. Mitsuba 3.9.1's own
``aov`` integrator renders its nested integrator twice and has no per-object mattes.

A Mitsuba plugin class derives from the classes of one variant: import this module after
``mi.set_variant`` (the adapter does, and reloads it when the variant changes). Importing it
registers the integrator as ``clsway_aov``.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

VARIANT = mi.variant()
if VARIANT is None:
    raise ImportError("choose a Mitsuba variant (mi.set_variant) before importing clsway.render.mitsuba_aov")

AOV_CHANNELS = ["coverage", "distance", "n.x", "n.y", "n.z", "albedo.r", "albedo.g", "albedo.b", "wind", "tree",
                "p.x", "p.y", "p.z", "next.x", "next.y", "next.z", "prev.x", "prev.y", "prev.z", "part",
                "sky.r", "sky.g", "sky.b", "ground", "shadow"]
SCALAR = VARIANT.startswith("scalar")


def _attribute(si, name: str, dims: int, active, default):
    """A mesh attribute at the hit where ``active``, else ``default``. The JIT variants select
    lanewise; the scalar variant has one lane and raises on a shape without the attribute, so it
    asks first."""
    if SCALAR:
        if not (active and si.shape is not None and si.shape.has_attribute(name)):
            return default
        return si.shape.eval_attribute_1(name, si) if dims == 1 else mi.Point3f(si.shape.eval_attribute_3(name, si))
    value = si.shape.eval_attribute_1(name, si, active) if dims == 1 else mi.Point3f(si.shape.eval_attribute_3(name, si, active))
    return dr.select(active, value, default)


def _has(si, name: str, hit):
    if SCALAR:
        return bool(hit) and si.shape is not None and si.shape.has_attribute(name)
    return hit & si.shape.has_attribute(name)


SKY_HORIZON_Y = 0.01  # the sky layer below the horizon: the sky just above it, in the same azimuth


class ClswayAov(mi.SamplingIntegrator):
    """First-hit passes, in the order of AOV_CHANNELS."""

    def __init__(self, props):
        super().__init__(props)
        # towards the sun's centre: the ground's shadow pass tests the forest against it
        self.sun = mi.ScalarVector3f(props.get("sun_x", 0.0), props.get("sun_y", 1.0), props.get("sun_z", 0.0))

    def sample(self, scene, sampler, ray, medium=None, active=True):
        si = scene.ray_intersect(ray, active)
        hit = si.is_valid()
        one = dr.select(hit, 1.0, 0.0)
        n = si.sh_frame.n
        # (the scalar variant has no shape, hence no BSDF, on a miss)
        albedo = mi.Color3f(0.0) if SCALAR and not hit else si.bsdf(ray).eval_diffuse_reflectance(si, hit)
        forest = _has(si, "vertex_tree", hit)
        tree = _attribute(si, "vertex_tree", 1, forest, 0.0)
        wind = _attribute(si, "vertex_wind", 1, forest, 0.0)
        part = _attribute(si, "vertex_part", 1, forest, 0.0)  # 1 leaf, 0 bark
        t = dr.select(hit, si.t, 0.0)
        p = dr.select(hit, si.p, mi.Point3f(0.0))  # a miss's p is not finite: select, not multiply
        moving = _has(si, "vertex_next", hit)
        nxt = _attribute(si, "vertex_next", 3, moving, p)
        prev = _attribute(si, "vertex_prev", 3, moving, p)
        # each frame is placed at its own level of detail: a copy that a neighbour shrank away is
        # NaN there (out of its BVH), and stands still for the vectors
        nxt = dr.select(dr.isfinite(nxt.x), nxt, p)
        prev = dr.select(dr.isfinite(prev.x), prev, p)
        sky = self._sky(scene, ray, active)
        ground = (bool(hit) and not forest) if SCALAR else hit & ~forest  # the only other shape is the ground
        blocked = False if SCALAR and not ground else scene.ray_test(si.spawn_ray(mi.Vector3f(self.sun)), ground)
        aovs = [one, t, n.x * one, n.y * one, n.z * one, albedo[0] * one, albedo[1] * one, albedo[2] * one,
                wind, tree, p.x, p.y, p.z, nxt.x, nxt.y, nxt.z, prev.x, prev.y, prev.z, part, sky[0], sky[1], sky[2],
                dr.select(ground, 1.0, 0.0), dr.select(ground & blocked, 1.0, 0.0)]
        return mi.Spectrum(0.0), hit, aovs

    @staticmethod
    def _sky(scene, ray, active):
        """The environment seen along the ray whatever is in front of it (a background plate);
        below the horizon, the horizon's sky, the colour distance fades the ground to."""
        env = scene.environment()
        if env is None:
            return mi.Color3f(0.0)
        d = dr.normalize(mi.Vector3f(ray.d.x, dr.maximum(ray.d.y, SKY_HORIZON_Y), ray.d.z))
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = -d
        return mi.Color3f(env.eval(si, active))

    def aov_names(self):
        return AOV_CHANNELS

    def to_string(self):
        return "ClswayAov[]"


ID_CHANNELS = ["tree", "part"]


class ClswayIds(mi.SamplingIntegrator):
    """The IDs alone (tree index + 1, 0 for none; part: 1 leaf, 0 bark), from the first hit: the
    Cryptomatte pass, drawn on a film of many pixels a pixel, one sample each."""

    def __init__(self, props):
        super().__init__(props)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        si = scene.ray_intersect(ray, active)
        forest = _has(si, "vertex_tree", si.is_valid())
        tree = _attribute(si, "vertex_tree", 1, forest, 0.0)
        part = _attribute(si, "vertex_part", 1, forest, 0.0)
        return mi.Spectrum(0.0), si.is_valid(), [tree, part]

    def aov_names(self):
        return ID_CHANNELS

    def to_string(self):
        return "ClswayIds[]"


mi.register_integrator("clsway_aov", lambda props: ClswayAov(props))
mi.register_integrator("clsway_ids", lambda props: ClswayIds(props))
