"""Run by Blender's Python (a venv with ``bpy``, or ``blender -b --python``): import a BVH or GLB that magjax wrote and
print, as one JSON line, the world position of every bone head at the given frames (Blender's axes) and the name of the
armature's active action (what plays when the file is opened).

    PYTHON blender_import.py FILE FRAME [FRAME ...]      (or: blender -b --python blender_import.py -- FILE FRAME ...)
"""

import json
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
path, frames = args[0], [int(f) for f in args[1:]]
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = 30
if path.endswith(".bvh"):
    bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, frame_start=1, use_fps_scale=False, update_scene_fps=False,
                            axis_forward="-Z", axis_up="Y", rotate_mode="NATIVE")
    first = 1  # the BVH importer keys frame 1 onwards
else:
    bpy.ops.import_scene.gltf(filepath=path)
    first = 0  # the glTF importer keys time 0 at frame 0
(armature,) = [o for o in scene.objects if o.type == "ARMATURE"]
heads = {}
for f in frames:
    scene.frame_set(f + first)
    bpy.context.view_layer.update()
    heads[f] = {b.name: list(armature.matrix_world @ b.head) for b in armature.pose.bones}
action = armature.animation_data.action if armature.animation_data else None  # what plays when the file is opened
print("MAGJAX " + json.dumps({"bones": [b.name for b in armature.data.bones], "heads": heads,
                              "action": action.name if action else None}))
