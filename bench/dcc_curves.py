"""Wind paths drawn in a real DCC: Blender imports clsway's layout, draws a Bezier, a poly and a
NURBS curve over the crowns, exports each as USD, and clsway reads them and simulates from one.

Blender is not a test dependency (the bpy wheel is about 400 MB): its half runs in its own venv.

    python bench/dcc_curves.py layout scenes/wind_corridor.toml out/dcc/layout.usda    (clsway's venv)
    /path/to/bpy-venv/bin/python bench/dcc_curves.py draw out/dcc/layout.usda out/dcc  (Blender 5)
    python bench/dcc_curves.py check scenes/wind_corridor.toml out/dcc                  (clsway's venv)

    python -m venv /tmp/bpy && /tmp/bpy/bin/pip install bpy==5.0.1 numpy

``draw`` prints what Blender's exporter wrote for each curve (prim, type, basis, wrap, up axis,
metersPerUnit); ``check`` prints what clsway read (control points, worst deviation of our spline
from the drawn curve) and simulates two frames of the corridor with its path from the Bezier.
The fixtures of tests/test_dcc_curves.py were made by ``draw`` (tests/fixtures/dcc/).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

CURVES = ("bezier", "poly", "nurbs")


def layout(scene: str, output: str) -> None:
    from clsway.usd import export_layout
    print(json.dumps(export_layout(scene, output)))


def draw(layout_path: str, folder: str) -> None:
    import bpy
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(Path(layout_path).resolve()))
    crowns = [o for o in bpy.data.objects if o.type == "MESH" and o.name.startswith("crown")]
    # The corridor's middle row (world z = 0, Blender y = 0 after the Y-up import), at crown
    # height: a road along x, drawn over the crowns the way an artist would, wavering a little.
    print(f"imported {len(bpy.data.objects)} objects, {len(crowns)} crowns")
    knots = [(-30.0, 0.0, 6.0), (-10.0, 1.5, 7.0), (10.0, -1.5, 6.5), (30.0, 0.0, 6.0)]
    for name in CURVES:
        data = bpy.data.curves.new(f"road_{name}", type="CURVE")
        data.dimensions = "3D"
        if name == "bezier":
            spline = data.splines.new("BEZIER")
            spline.bezier_points.add(len(knots) - 1)
            for p, xyz in zip(spline.bezier_points, knots):
                p.co = xyz
                p.handle_left_type = p.handle_right_type = "AUTO"
        else:
            spline = data.splines.new("POLY" if name == "poly" else "NURBS")
            spline.points.add(len(knots) - 1)
            for p, xyz in zip(spline.points, knots):
                p.co = (*xyz, 1.0)
            if name == "nurbs":
                spline.order_u = 4
                spline.use_endpoint_u = True
        obj = bpy.data.objects.new(f"road_{name}", data)
        bpy.context.scene.collection.objects.link(obj)
        for o in bpy.data.objects:
            o.select_set(o is obj)
        bpy.context.view_layer.objects.active = obj
        path = out / f"road_{name}.usda"
        bpy.ops.wm.usd_export(filepath=str(path.resolve()), selected_objects_only=True, export_materials=False)
        print(f"{name}: wrote {path}")
    print("scene unit scale", bpy.context.scene.unit_settings.scale_length)


def describe(path: Path) -> dict:
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(str(path))
    out = {"upAxis": UsdGeom.GetStageUpAxis(stage), "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage),
           "metersPerUnit_authored": UsdGeom.StageHasAuthoredMetersPerUnit(stage), "curves": []}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            c = UsdGeom.BasisCurves(prim)
            out["curves"].append({"prim": str(prim.GetPath()), "schema": "BasisCurves", "type": c.GetTypeAttr().Get(),
                                  "basis": c.GetBasisAttr().Get(), "wrap": c.GetWrapAttr().Get(),
                                  "points": len(c.GetPointsAttr().Get())})
        elif prim.IsA(UsdGeom.NurbsCurves):
            c = UsdGeom.NurbsCurves(prim)
            out["curves"].append({"prim": str(prim.GetPath()), "schema": "NurbsCurves", "order": list(c.GetOrderAttr().Get()),
                                  "points": len(c.GetPointsAttr().Get()), "knots": len(c.GetKnotsAttr().Get())})
    return out


def check(scene_path: str, folder: str) -> None:
    import shutil
    import tempfile
    import clsway
    from clsway.jobs import info
    from clsway.usd_curves import read_curve
    for name in CURVES:
        path = Path(folder) / f"road_{name}.usda"
        curve = read_curve(path)
        print(json.dumps({"file": str(path), "wrote": describe(path), "read": {
            "kind": curve.kind, "source": curve.source_kind, "control_points": len(curve.points),
            "deviation_cm": round(100 * curve.deviation, 3), "start": curve.points[0].round(3).tolist(),
            "end": curve.points[-1].round(3).tolist()}}))
    with tempfile.TemporaryDirectory() as tmp:
        scene_file = Path(tmp) / "corridor_from_blender.toml"
        shutil.copy(Path(folder) / "road_bezier.usda", Path(tmp) / "road.usda")
        text = Path(scene_path).read_text()
        start = text.index("points = [[")
        end = text.index("\n", start)
        scene_file.write_text(text[:start] + 'curve = "road.usda"' + text[end:])
        scene = clsway.load_scene(scene_file)
        cache = clsway.simulate(scene, Path(tmp) / "cache", frames="1-2", progress=False)
        frame = cache.frame(2)
        print(json.dumps({"simulated": scene_file.name, "frames": cache.frames,
                          "wind_hit_particles": frame.stats.get("wind_hit_particles"),
                          "info": info(scene)["winds"][0]}))


if __name__ == "__main__":
    command, *rest = sys.argv[1:]
    {"layout": layout, "draw": draw, "check": check}[command](*rest)
