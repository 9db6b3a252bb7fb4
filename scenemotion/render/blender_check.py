"""Blender headless check of a skinned motion.glb (run by Blender's Python, not ours): `blender -b -P
blender_check.py -- MOTION_GLB OUT_JSON [ROOM_GLB PNG FRAME]`.

Imports the file at 30 fps, reports what Blender made of it (armatures, bones, actions, frame range) and
the evaluated (skinned) body vertices at a few frames, in Blender's z-up world, which is our world;
with ROOM_GLB it also imports the room and renders FRAME to PNG (Cycles, CPU) from a camera above a
corner of the room looking at the body. Used by tests/test_skinned_export.py; not part of the pipeline.
"""

import json
import sys

try:
    import numpy
except ImportError:  # Debian's blender does not pull in python3-numpy, which its glTF add-on needs
    print("blender_check: Blender's Python has no numpy (apt-get install python3-numpy)")
    sys.exit(3)

numpy.bool = bool  # Blender 3.4's glTF add-on still uses numpy.bool, gone from numpy >= 1.24

import bpy  # noqa: E402
from mathutils import Vector  # noqa: E402


def main(argv):
    motion, out_json = argv[0], argv[1]
    room = argv[2] if len(argv) > 2 else None
    png = argv[3] if len(argv) > 3 else None
    frame = int(argv[4]) if len(argv) > 4 else 1
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    bpy.ops.import_scene.gltf(filepath=motion)
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    actions = [a.name for a in bpy.data.actions]
    report = {"armatures": len(armatures), "bones": [len(a.data.bones) for a in armatures], "actions": actions,
              "action_frame_range": [list(a.frame_range) for a in bpy.data.actions],
              "meshes": [m.name for m in meshes], "fps": scene.render.fps, "frames": {}}
    body = next(m for m in meshes if any(mod.type == "ARMATURE" for mod in m.modifiers))
    start = int(round(bpy.data.actions[0].frame_range[0])) if bpy.data.actions else 0
    end = int(round(bpy.data.actions[0].frame_range[1])) if bpy.data.actions else 0
    for f in sorted({start, (start + end) // 2, end}):
        scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = body.evaluated_get(dg)
        mesh = ev.to_mesh()
        mw = ev.matrix_world
        report["frames"][str(f - start)] = [list(mw @ v.co) for v in mesh.vertices]
        ev.to_mesh_clear()
    if room:
        bpy.ops.import_scene.gltf(filepath=room)
        scene.frame_set(start + frame)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = body.evaluated_get(dg)
        mesh = ev.to_mesh()
        pts = [ev.matrix_world @ v.co for v in mesh.vertices]
        center = sum(pts, Vector()) / len(pts)
        ev.to_mesh_clear()
        room_obj = next(o for o in bpy.data.objects if o.type == "MESH" and o is not body)
        corners = [room_obj.matrix_world @ Vector(c) for c in room_obj.bound_box]
        lo = Vector([min(c[i] for c in corners) for i in range(3)])
        hi = Vector([max(c[i] for c in corners) for i in range(3)])
        far = max(((x, y) for x in (lo.x, hi.x) for y in (lo.y, hi.y)),
                  key=lambda p: (p[0] - center.x) ** 2 + (p[1] - center.y) ** 2)
        eye = Vector((0.8 * far[0] + 0.2 * center.x, 0.8 * far[1] + 0.2 * center.y, hi.z + 0.6))
        cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        scene.collection.objects.link(cam)
        cam.location = eye
        cam.rotation_euler = (center - eye).to_track_quat("-Z", "Y").to_euler()
        cam.data.lens = 24
        scene.camera = cam
        sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
        sun.data.energy = 4.0
        sun.rotation_euler = (0.6, 0.2, 0.8)
        scene.collection.objects.link(sun)
        world = bpy.data.worlds.new("world")
        world.color = (0.6, 0.6, 0.6)
        scene.world = world
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = 8
        scene.cycles.use_denoising = False
        scene.render.resolution_x, scene.render.resolution_y = 640, 480
        scene.render.filepath = png
        bpy.ops.render.render(write_still=True)
        report["png"] = png
        report["body_center"] = list(center)
    with open(out_json, "w") as fh:
        json.dump(report, fh)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:])
