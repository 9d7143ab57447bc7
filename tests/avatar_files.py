"""Avatar files of our own making, as people bring them: the ICT head (from the sample data, decimated) split
into three primitives (skin, eyeballs, teeth) of one skinned mesh, a body of its own, a small humanoid
skeleton posed away from its bind pose, a texture, an animation, extras and an extension no tool knows; as GLB,
VRM 1.0 (``VRMC_vrm``) or VRM 0.x (``VRM``)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np

from keyshapes.gltf_document import ELEMENT_ARRAY_BUFFER, Document
from keyshapes.landmarks import save_landmarks

VALIDATE = Path(__file__).resolve().parents[1] / "app" / "web" / "validate.mjs"

LIFT = np.array([0.0, 1.5, 0.0])  # the head stands where a person's does
# (name, parent, bind position in metres): VRM 1.0's required humanoid bones and a neck
BONES = [
    ("hips", None, (0, 0.95, 0)), ("spine", "hips", (0, 1.05, 0)), ("chest", "spine", (0, 1.18, 0)),
    ("neck", "chest", (0, 1.30, 0)), ("head", "neck", (0, 1.38, 0)),
    ("leftUpperArm", "chest", (0.18, 1.25, 0)), ("leftLowerArm", "leftUpperArm", (0.42, 1.25, 0)),
    ("leftHand", "leftLowerArm", (0.65, 1.25, 0)),
    ("rightUpperArm", "chest", (-0.18, 1.25, 0)), ("rightLowerArm", "rightUpperArm", (-0.42, 1.25, 0)),
    ("rightHand", "rightLowerArm", (-0.65, 1.25, 0)),
    ("leftUpperLeg", "hips", (0.09, 0.9, 0)), ("leftLowerLeg", "leftUpperLeg", (0.09, 0.5, 0)),
    ("leftFoot", "leftLowerLeg", (0.09, 0.08, 0)),
    ("rightUpperLeg", "hips", (-0.09, 0.9, 0)), ("rightLowerLeg", "rightUpperLeg", (-0.09, 0.5, 0)),
    ("rightFoot", "rightLowerLeg", (-0.09, 0.08, 0)),
]
NOD = 8.0  # degrees the neck is bent forward in the scene, away from the bind pose
UNKNOWN = "EXT_rgbd_retarget_test_unknown"


def _quat_x(degrees: float) -> list:
    a = np.radians(degrees) / 2
    return [float(np.sin(a)), 0.0, 0.0, float(np.cos(a))]


def head_parts(ict):
    """(name, vertices, faces, joint weights) for the skin (ICT skin decimated to 1/3, with its landmarks),
    the eyeballs and the teeth, in metres, lifted to standing height."""
    from keyshapes.variants import remeshed, skin_avatar

    skin, _ = remeshed(skin_avatar(ict), 1 / 3)
    parts = [("Skin", skin.neutral, skin.faces)]
    for name, labels in (("Eyes", ("eyeball_left", "eyeball_right")), ("Teeth", ("teeth",))):
        keep = np.isin(ict.vertex_part[ict.faces[:, 0]], [ict.part_names.index(x) for x in labels])
        sub, _ = ict.restricted(np.flatnonzero(keep))
        parts.append((name, sub.neutral, sub.faces))
    return [(name, v + LIFT, f) for name, v, f in parts], skin.landmarks


def build(ict, folder, kind: str = "glb"):
    """Write the avatar (`kind`: "glb", "vrm1" or "vrm0") and its landmark file into `folder`; return both
    paths."""
    parts, landmarks = head_parts(ict)
    # VRM 0.x avatars face -z (VRM 1.0 and glTF: +z): the same avatar turned half round about y
    turn = np.diag([-1.0, 1.0, -1.0]) if kind == "vrm0" else np.eye(3)
    sign = -1.0 if kind == "vrm0" else 1.0  # a turn about x, seen from behind, is the opposite turn
    parts = [(name, v @ turn, f) for name, v, f in parts]
    bones = [(name, parent, tuple(np.asarray(at) @ turn)) for name, parent, at in BONES]
    doc = Document({"asset": {"version": "2.0", "generator": "rgbd-retarget tests"}, "scene": 0,
                    "extensionsUsed": [UNKNOWN]}, path="test avatar")
    gltf = doc.json
    bone = {name: i for i, (name, _, _) in enumerate(BONES)}
    nodes = []
    for name, parent, at in bones:
        offset = np.subtract(at, bones[bone[parent]][2]) if parent else np.asarray(at)
        nodes.append({"name": name, "translation": [float(x) for x in offset]})
        if parent:
            nodes[bone[parent]].setdefault("children", []).append(bone[name])
    nodes[bone["neck"]]["rotation"] = _quat_x(sign * NOD)
    bind_world = {name: np.eye(4) for name, _, _ in BONES}
    for name, _, at in bones:
        bind_world[name][:3, 3] = at
    ibm = np.stack([np.linalg.inv(bind_world[name]).T for name, _, _ in BONES]).astype(np.float32)

    images = [_png()]
    gltf["images"] = [{"bufferView": doc._view(images[0]), "mimeType": "image/png", "name": "skin"}]
    gltf["samplers"] = [{"magFilter": 9729, "minFilter": 9729}]
    gltf["textures"] = [{"source": 0, "sampler": 0}]
    gltf["materials"] = [
        {"name": "Skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0}},
        {"name": "Eyes", "pbrMetallicRoughness": {"baseColorFactor": [0.95, 0.95, 0.95, 1], "metallicFactor": 0.0}},
        {"name": "Teeth", "pbrMetallicRoughness": {"baseColorFactor": [0.9, 0.88, 0.8, 1], "metallicFactor": 0.0}},
        {"name": "Body", "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.3, 0.6, 1], "metallicFactor": 0.0}},
    ]
    primitives = []
    neck_y, head_y = BONES[bone["neck"]][2][1], BONES[bone["head"]][2][1]
    for m, (name, v, f) in enumerate(parts):
        # the lower neck blends into the neck bone: a real skin, not one rigid bone
        w_head = np.clip((v[:, 1] - neck_y) / (head_y - neck_y), 0, 1)
        weights = np.stack([w_head, 1 - w_head, 0 * w_head, 0 * w_head], 1).astype(np.float32)
        joints = np.array([bone["head"], bone["neck"], 0, 0], np.uint16) * (weights > 0)  # glTF: 0 where unused
        attributes = {
            "POSITION": doc.add_accessor(v.astype(np.float32), "VEC3", bounds=True),
            "NORMAL": doc.add_accessor(_normals(v, f), "VEC3"),
            "JOINTS_0": doc.add_accessor(joints.astype(np.uint16), "VEC4"),
            "WEIGHTS_0": doc.add_accessor(weights, "VEC4"),
        }
        if name == "Skin":  # a front projection: enough to see the texture ride on the face
            uv = (v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0)
            attributes["TEXCOORD_0"] = doc.add_accessor((uv * [1, -1] + [0, 1]).astype(np.float32), "VEC2")
        primitives.append({"attributes": attributes, "material": m,
                           "indices": doc.add_accessor(f.astype(np.uint32).ravel(), "SCALAR",
                                                       ELEMENT_ARRAY_BUFFER)})
    body_v, body_f = _box([-0.17, 0.85, -0.1], [0.17, 1.27, 0.1])
    body = {"attributes": {"POSITION": doc.add_accessor(body_v, "VEC3", bounds=True),
                           "JOINTS_0": doc.add_accessor(np.tile(np.array([bone["chest"], bone["spine"], 0, 0],
                                                                         np.uint16), (len(body_v), 1)), "VEC4"),
                           "WEIGHTS_0": doc.add_accessor(np.tile(np.array([0.5, 0.5, 0, 0], np.float32),
                                                                 (len(body_v), 1)), "VEC4")},
            "indices": doc.add_accessor(body_f, "SCALAR", ELEMENT_ARRAY_BUFFER), "material": 3}
    gltf["meshes"] = [{"name": "Head", "primitives": primitives, "extras": {"artist": "tests"}},
                      {"name": "Body", "primitives": [body]}]
    joints = list(range(len(BONES)))
    gltf["skins"] = [{"name": "Armature", "joints": joints, "skeleton": bone["hips"],
                      "inverseBindMatrices": doc.add_accessor(ibm.reshape(len(BONES), 16), "MAT4", None)}]
    root = len(nodes)
    # skinned meshes at the scene's root, as glTF asks (their node's transform would be ignored anyway)
    nodes += [{"name": "Armature", "children": [bone["hips"]],
               "extensions": {UNKNOWN: {"kept": True}}, "extras": {"note": "kept as it was"}},
              {"name": "Face", "mesh": 0, "skin": 0}, {"name": "Torso", "mesh": 1, "skin": 0}]
    gltf["nodes"] = nodes
    gltf["scenes"] = [{"name": "Scene", "nodes": [root, root + 1, root + 2]}]
    times = np.array([0.0, 0.5, 1.0], np.float32)
    turns = np.array([_quat_x(0), _quat_x(-12 * sign), _quat_x(0)], np.float32)
    gltf["animations"] = [{"name": "nod", "channels": [{"sampler": 0, "target": {"node": bone["head"],
                                                                                   "path": "rotation"}}],
                           "samplers": [{"input": doc.add_accessor(times, "SCALAR", None, bounds=True),
                                         "output": doc.add_accessor(turns, "VEC4", None)}]}]
    if kind == "vrm1":
        doc.add_extension("VRMC_vrm")
        gltf["extensions"] = {"VRMC_vrm": {
            "specVersion": "1.0",
            "meta": {"name": "ICT test head", "version": "1", "authors": ["rgbd-retarget tests"],
                     "licenseUrl": "https://vrm.dev/licenses/1.0/", "avatarPermission": "onlyAuthor",
                     "commercialUsage": "personalNonProfit", "allowRedistribution": False,
                     "modification": "prohibited", "creditNotation": "required"},
            "humanoid": {"humanBones": {name: {"node": bone[name]} for name, _, _ in BONES}},
            "lookAt": {"type": "expression", "offsetFromHeadBone": [0, 0.06, 0.06]},
        }}
    elif kind == "vrm0":
        doc.add_extension("VRM")
        gltf["extensions"] = {"VRM": {
            "specVersion": "0.0", "meta": {"title": "ICT test head", "author": "rgbd-retarget tests"},
            "humanoid": {"humanBones": [{"bone": name, "node": bone[name]} for name, _, _ in BONES]},
            "blendShapeMaster": {"blendShapeGroups": []},
        }}
    suffix = ".glb" if kind == "glb" else ".vrm"
    path = folder / f"avatar-{kind}{suffix}"
    doc.save(path)
    marks = folder / f"avatar-{kind}.json"
    save_landmarks(marks, landmarks)  # on the skin, the scene's first primitive: its face indices are the scene's
    return path, marks


def validate(*paths) -> list:
    """The Khronos glTF validator's report line for each file (node, from the Makefile's npm install)."""
    done = subprocess.run(["node", str(VALIDATE), *map(str, paths)], capture_output=True, text=True, timeout=120)
    assert done.stdout, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines()]


def _normals(v, f):
    from keyshapes.gradients import vertex_normals

    return vertex_normals(v, f).astype(np.float32)


def _box(lo, hi):
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                       np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], np.uint32)
    return corners, faces.ravel()


def _png() -> bytes:
    import cv2

    y, x = np.mgrid[0:64, 0:64]
    image = np.stack([150 + 40 * ((x // 8 + y // 8) % 2), 170 + 0 * x, 220 + 0 * x], axis=2).astype(np.uint8)
    return cv2.imencode(".png", image)[1].tobytes()  # BGR: a warm skin tone with a faint check



if __name__ == "__main__":  # python tests/avatar_files.py FOLDER: the test avatars, to try the commands on
    import sys

    from app.data import ict_dir
    from keyshapes.ict import load_ict

    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    for kind in ("glb", "vrm1", "vrm0"):
        print(*build(load_ict(ict_dir()), out, kind))
