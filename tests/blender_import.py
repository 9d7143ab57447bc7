"""Run by Blender (`blender -b --python tests/blender_import.py -- FILE.glb T1 T2 ...`): import the file with
Blender's own glTF importer and print, as one JSON line, each shape-key action and the shape keys' values at
the given times (seconds), as Blender's animation system evaluates them."""

import json
import sys

import bpy
import numpy

# Debian's Blender 3.4 importer still spells numpy.bool, which numpy 1.24 (Debian's too) removed
numpy.bool = bool

argv = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=argv[0])
scene = bpy.context.scene
fps = scene.render.fps / scene.render.fps_base
report = {"actions": {}, "values": {}}
for action in bpy.data.actions:
    if action.id_root == "KEY":
        report["actions"][action.name] = len(action.fcurves)
for ob in bpy.data.objects:
    keys = ob.data.shape_keys if ob.type == "MESH" else None
    if keys is None or keys.animation_data is None:
        continue
    start = 0.0
    for track in keys.animation_data.nla_tracks:  # the importer puts each glTF animation on a track of its own
        track.mute = False
        start = track.strips[0].frame_start - track.strips[0].action_frame_start  # where glTF's time 0 went
    for t in map(float, argv[1:]):
        at = start + t * fps
        scene.frame_set(int(at), subframe=at - int(at))
        report["values"].setdefault(ob.name, []).append(
            {k.name: k.value for k in keys.key_blocks if k.name in ("jawOpen", "eyeBlink_L", "eyeBlink_R")})
print("BLENDER " + json.dumps(report))
