"""Blender as a real client of clsway's outputs: import the USD headless and compare the
evaluated mesh positions at a few frames with the frame cache; load an EXR through the
compositor's Image node, list the passes it offers, and extract one tree with its Cryptomatte
node, compared with the matte decoded from the EXR's own channels.

Blender is not a test dependency (the bpy wheel is about 400 MB); this check runs in its own
virtual environment, in two halves, because bpy and clsway's environment need not be the same:

    python bench/usd_blender.py dump SCENE --cache DIR -o forest.usd --frames 1,24,48 --expected expected.npz
        (clsway's venv: exports the USD if it is missing, writes the cache's positions of the
        first and last tree at those frames to expected.npz)
    /path/to/bpy-venv/bin/python bench/usd_blender.py check forest.usd expected.npz
        (the bpy venv: imports the USD, prints what Blender sees and the largest difference)

    /path/to/bpy-venv/bin/python bench/usd_blender.py exr out/forest.0002.exr tree_0003 960 540 matte.exr
        (the bpy venv: the passes Blender sees, and its Cryptomatte node's matte of tree_0003)
    python bench/usd_blender.py matte out/forest.0002.exr tree_0003 matte.exr
        (clsway's venv: Blender's matte against the EXR's CryptoObject ranks)

    python -m venv /tmp/bpy && /tmp/bpy/bin/pip install bpy==5.0.1 numpy
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def dump(args) -> None:
    import clsway
    from clsway.usd import export_usd, tree_name
    scene = clsway.load_scene(args.scene)
    cache = clsway.open_cache(args.cache)
    frames = [int(f) for f in args.frames.split(",")]
    if not Path(args.output).exists():
        export_usd(scene, cache, args.output, frames=frames, progress=False)
    top = cache.topology
    trees = sorted({0, top.tree_count - 1})
    out = {}
    for f in frames:
        frame = cache.frame(f)
        for t in trees:
            out[f"{tree_name(t)}/leaves/{f}"] = frame.leaf_positions[top.leaf_vertex_tree == t]
            out[f"{tree_name(t)}/bark/{f}"] = frame.branch_positions[top.branch_vertex_tree == t]
    np.savez(args.expected, **out)
    print(json.dumps({"usd": str(args.output), "frames": frames, "trees": trees, "arrays": len(out)}))


def check(args) -> None:
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(Path(args.usd).resolve()))
    scene = bpy.context.scene
    expected = np.load(args.expected)
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    report = {"blender": bpy.app.version_string, "objects": len(bpy.data.objects), "meshes": len(meshes),
              "cameras": sum(o.type == "CAMERA" for o in bpy.data.objects),
              "curves": sum(o.type in ("CURVE", "CURVES") for o in bpy.data.objects),  # the wind paths
              "fps": scene.render.fps, "frame_range": [scene.frame_start, scene.frame_end], "compared": []}
    by_path = {}
    for o in meshes:  # named after its prim (".001" added to repeats); the parent is the tree's Xform
        parent = o.parent.name.split(".")[0] if o.parent is not None else ""
        by_path[f"{parent}/{o.name.split('.')[0]}"] = o
    worst = 0.0
    for key in expected.files:
        tree, part, frame = key.split("/")
        obj = by_path.get(f"{tree}/{part}")
        if obj is None:
            raise SystemExit(f"Blender has no mesh {tree}/{part}; it has e.g. {sorted(by_path)[:4]}")
        scene.frame_set(int(frame))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        local = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", local)
        m = np.array(evaluated.matrix_world)
        world_z_up = local.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        evaluated.to_mesh_clear()
        # Blender is Z up; the USD (and the cache) Y up: Blender's import turned +Y to +Z
        y_up = np.column_stack([world_z_up[:, 0], world_z_up[:, 2], -world_z_up[:, 1]])
        want = expected[key]
        if len(y_up) != len(want):
            raise SystemExit(f"{key}: Blender has {len(y_up)} vertices, the cache {len(want)}")
        diff = float(np.abs(y_up - want).max())
        worst = max(worst, diff)
        report["compared"].append({"mesh": f"{tree}/{part}", "frame": int(frame), "vertices": len(want), "max_diff_m": diff})
    report["max_diff_m"] = worst
    print(json.dumps(report, indent=1))
    if worst > 1e-4:
        sys.exit(1)


def exr(args) -> None:
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    image = bpy.data.images.load(str(Path(args.exr).resolve()))
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height  # a multilayer image reads 0 x 0
    scene.render.resolution_percentage = 100
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))  # rendering runs the compositor: needs one
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    tree = bpy.data.node_groups.new("comp", "CompositorNodeTree")
    scene.compositing_node_group = tree
    node = tree.nodes.new("CompositorNodeImage")
    node.image = image
    crypto = tree.nodes.new("CompositorNodeCryptomatteV2")
    crypto.source, crypto.image = "IMAGE", image
    layers = [i.identifier for i in crypto.bl_rna.properties["layer_name"].enum_items]
    crypto.layer_name = "CryptoObject"
    crypto.matte_id = args.name
    tree.links.new(node.outputs["Combined"], crypto.inputs["Image"])
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    out = tree.nodes.new("NodeGroupOutput")
    tree.links.new(crypto.outputs["Matte"], out.inputs[0])
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render()
    bpy.data.images["Render Result"].save_render(str(Path(args.output).resolve()))
    print(json.dumps({"blender": bpy.app.version_string, "passes": [o.name for o in node.outputs],
                      "cryptomatte_layers": layers, "matte": args.output}, indent=1))


def matte(args) -> None:
    import OpenEXR
    with OpenEXR.File(str(args.exr), separate_channels=True) as f:
        channels, header = {k: v.pixels for k, v in f.channels().items()}, dict(f.header())
    with OpenEXR.File(str(args.blender), separate_channels=True) as f:
        blender = f.channels()["R"].pixels.astype(np.float64)
    from clsway.render.cryptomatte import name_id
    target = np.float32(name_id(args.name)).view(np.uint32)
    ours = np.zeros(blender.shape)
    for k in range(3):
        for idc, covc in (("R", "G"), ("B", "A")):
            ids = channels[f"CryptoObject{k:02d}.{idc}"].astype(np.float32).view(np.uint32)
            ours += np.where(ids == target, channels[f"CryptoObject{k:02d}.{covc}"], 0.0)
    report = {"name": args.name, "pixels_covered": int((ours > 0).sum()), "coverage_sum": float(ours.sum()),
              "blender_coverage_sum": float(blender.sum()), "max_diff": float(np.abs(ours - blender).max())}
    print(json.dumps(report))
    if report["max_diff"] > 1e-3 or report["pixels_covered"] == 0:
        sys.exit(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("dump")
    d.add_argument("scene")
    d.add_argument("--cache", required=True)
    d.add_argument("-o", "--output", required=True)
    d.add_argument("--frames", default="1,2")
    d.add_argument("--expected", default="expected.npz")
    c = sub.add_parser("check")
    c.add_argument("usd")
    c.add_argument("expected")
    e = sub.add_parser("exr")
    e.add_argument("exr")
    e.add_argument("name")
    e.add_argument("width", type=int)
    e.add_argument("height", type=int)
    e.add_argument("output")
    m = sub.add_parser("matte")
    m.add_argument("exr")
    m.add_argument("name")
    m.add_argument("blender")
    args = parser.parse_args()
    {"dump": dump, "check": check, "exr": exr, "matte": matte}[args.command](args)


if __name__ == "__main__":
    main()
