"""Avatar files of our own making, as people bring them: the ICT head (from the sample data, decimated) split
into three primitives (skin, eyeballs, teeth) of one skinned mesh, a body of its own, a small humanoid
skeleton posed away from its bind pose, a texture, an animation, extras and an extension no tool knows; as GLB,
VRM 1.0 (``VRMC_vrm``) or VRM 0.x (``VRM``). The same skinned file with a head laid out as VRoid Studio exports
one (`vroid_parts`), and a low-poly game character as an OBJ in UV charts (`game_character`)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np

from rgbd_retarget.keyshapes.files.gltf_document import ELEMENT_ARRAY_BUFFER, Document
from rgbd_retarget.keyshapes.landmarks import save_landmarks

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
COLOURS = {"Eyes": (0.95, 0.95, 0.95, 1), "Teeth": (0.9, 0.88, 0.8, 1)}


def _quat_x(degrees: float) -> list:
    a = np.radians(degrees) / 2
    return [float(np.sin(a)), 0.0, 0.0, float(np.cos(a))]


def head_parts(ict):
    """(name, vertices, faces, joint weights) for the skin (ICT skin decimated to 1/3, with its landmarks),
    the eyeballs and the teeth, in metres, lifted to standing height."""
    from rgbd_retarget.keyshapes.truth.variants import remeshed, skin_avatar

    skin, _ = remeshed(skin_avatar(ict), 1 / 3)
    parts = [("Skin", skin.neutral, skin.faces)]
    for name, labels in (("Eyes", ("eyeball_left", "eyeball_right")), ("Teeth", ("teeth",))):
        keep = np.isin(ict.vertex_part[ict.faces[:, 0]], [ict.part_names.index(x) for x in labels])
        sub, _ = ict.restricted(np.flatnonzero(keep))
        parts.append((name, sub.neutral, sub.faces))
    return [(name, v + LIFT, f) for name, v, f in parts], skin.landmarks


# Heads that are not human, as `warped_space` makes them: a long snout with side-facing eyes (a horse, a goat)
# and a big-eyed cartoon (eyes 1.8x, a wide mouth, a short muzzle)
SNOUTED = (("snout", {"length": 0.6}), ("side_eyes", {"angle": 55.0}))
BIG_EYED = (("bigger_eyes", {"factor": 1.8}), ("wider_mouth", {"factor": 1.3}), ("snout", {"length": 0.3}))


def warped_space(v, points, warps):
    """The map of space that `warps` (`(name, kwargs)`, `keyshapes.truth.variants`) make of a head whose skin
    has vertices `v` and landmark points `points`, each warp after the last (its points where the last left
    them), so that every piece of the head (eyeballs, teeth, brows) moves with the skin."""
    from rgbd_retarget.keyshapes.truth.variants import WARPS, side_eyes

    table = {**WARPS, "side_eyes": side_eyes}
    stages = []
    for name, kwargs in warps:
        stages.append((table[name], points, kwargs))
        points = table[name](points, points, **kwargs)

    def apply(x):
        for warp, at, kwargs in stages:
            x = warp(x, at, **kwargs)
        return x
    return apply


def creature_parts(ict, warps):
    """`head_parts` (skin with holes at the eyes, eyeballs and teeth as pieces of their own) under `warps`,
    every piece moved by the same map of space; the landmarks ride on the skin: (parts, landmarks) for `build`."""
    parts, marks = head_parts(ict)
    skin_v, skin_f = parts[0][1], parts[0][2]
    move = warped_space(skin_v, marks.positions(skin_v, skin_f), warps)
    return [(name, move(v), f) for name, v, f in parts], marks


def vroid_parts(ict):
    """A head laid out as VRoid Studio exports one (its material names, eight face primitives): the skin with a
    UV seam down the back of the head, brows, eyelashes and eyelines floating just over the skin, eye whites,
    irises and highlights on the eyeballs, teeth, a tongue, and hair bigger than the head; MToon materials.
    (parts, landmarks) for `build`: the landmarks are the truth that `landmarks auto` is measured against."""
    from rgbd_retarget.keyshapes.method.gradients import vertex_normals
    from rgbd_retarget.keyshapes.landmarks import dlib

    ((_, skin_v, skin_f), (_, eyes_v, eyes_f), (_, teeth_v, teeth_f)), marks = head_parts(ict)
    points = marks.positions(skin_v, skin_f)
    normals = vertex_normals(skin_v, skin_f)
    chain = lambda *ids: points[[dlib(i) for i in ids]]  # noqa: E731

    def strip(line, radius, lift, above=0.0):
        """Skin faces within `radius` of the polyline `line` (and at least `above` over it), copied `lift`
        metres off the skin along its normals: a piece that floats just in front of the face."""
        a, b = line[:-1], line[1:]
        c = skin_v[skin_f].mean(axis=1)
        t = np.clip(np.einsum("fsk,sk->fs", c[:, None] - a, b - a) / ((b - a) ** 2).sum(1), 0, 1)
        near = a + t[..., None] * (b - a)
        d = np.linalg.norm(c[:, None] - near, axis=2)
        s = np.argmin(d, axis=1)
        keep = (d.min(axis=1) < radius) & (c[:, 1] - near[np.arange(len(c)), s, 1] >= above)
        used, faces = np.unique(skin_f[keep], return_inverse=True)
        return skin_v[used] + lift * normals[used], faces.reshape(-1, 3)

    brows = [strip(chain(17, 18, 19, 20, 21), 0.005, 0.0015), strip(chain(22, 23, 24, 25, 26), 0.005, 0.0015)]
    lashes = [strip(chain(36, 37, 38, 39), 0.0022, 0.0012, 0.0005), strip(chain(42, 43, 44, 45), 0.0022, 0.0012,
                                                                                0.0005)]
    lines = [strip(chain(36, 37, 38, 39), 0.0015, 0.0006), strip(chain(42, 43, 44, 45), 0.0015, 0.0006)]
    whites, irises, highlights = [], [], []
    for side in (eyes_v[:, 0] > 0, eyes_v[:, 0] < 0):
        faces = eyes_f[side[eyes_f].all(axis=1)]
        used, f = np.unique(faces, return_inverse=True)
        v, f = eyes_v[used], f.reshape(-1, 3)
        centre = v.mean(axis=0)
        whites.append((v, f))
        for out, direction, angle, scale in ((irises, (0, 0, 1), 24, 1.012), (highlights, (0.3, 0.35, 1), 7, 1.03)):
            direction = np.asarray(direction) / np.linalg.norm(direction)
            inside = ((v - centre) / np.linalg.norm(v - centre, axis=1, keepdims=True)) @ direction > \
                np.cos(np.radians(angle))
            cap_used, cap_f = np.unique(f[inside[f].all(axis=1)], return_inverse=True)
            out.append((centre + scale * (v[cap_used] - centre), cap_f.reshape(-1, 3)))
    tongue_keep = np.isin(ict.vertex_part[ict.faces[:, 0]], [ict.part_names.index("gums_and_tongue")])
    tongue, _ = ict.restricted(np.flatnonzero(tongue_keep))
    # hair: the top and back of the head, an eighth bigger, hanging to the shoulders behind the neck
    centre = skin_v.mean(axis=0)
    rel = skin_v - centre
    crown = (rel[:, 1] > points[dlib(19)][1] - centre[1] + 0.02) | (rel[:, 2] < -0.03)
    used, f = np.unique(skin_f[crown[skin_f].all(axis=1)], return_inverse=True)
    hair_v = centre + 1.12 * rel[used] + [0, 0.01, -0.01]
    hair_v[:, 1] -= 0.25 * np.clip(-(hair_v[:, 2] - centre[2]) / 0.1, 0, 1) * (hair_v[:, 1] < centre[1])
    hair = (hair_v, f.reshape(-1, 3))
    mtoon = {"mtoon": True}
    dark = {"mtoon": True, "colour": (0.15, 0.1, 0.08, 1)}
    parts = [("N00_000_00_Face_00_SKIN (Instance)", *_seamed(skin_v, skin_f), mtoon)]
    for name, pieces, extra in (("N00_000_00_FaceBrow_00_FACE (Instance)", brows, dark),
                                ("N00_000_00_FaceEyelash_00_FACE (Instance)", lashes, dark),
                                ("N00_000_00_FaceEyeline_00_FACE (Instance)", lines, dark),
                                ("N00_000_00_EyeWhite_00_EYE (Instance)", whites, {"mtoon": True,
                                                                                   "colour": (1, 1, 1, 1)}),
                                ("N00_000_00_EyeIris_00_EYE (Instance)", irises, {"mtoon": True,
                                                                                  "colour": (0.3, 0.2, 0.5, 1)}),
                                ("N00_000_00_EyeHighlight_00_EYE (Instance)", highlights,
                                 {"mtoon": True, "colour": (1, 1, 1, 1)})):
        parts.append((name, *_joined(pieces), None, extra))
    parts += [("N00_000_00_FaceMouth_00_FACE (Instance)", teeth_v, teeth_f, None, {"mtoon": True}),
              ("Tongue", tongue.neutral + LIFT, tongue.faces, None, {"mtoon": True, "colour": (0.8, 0.4, 0.4, 1)}),
              ("N00_000_Hair_00_HAIR (Instance)", *hair, None, {"mtoon": True, "colour": (0.35, 0.2, 0.12, 1)})]
    return parts, marks


def game_character(ict, folder, warps=()) -> tuple[Path, np.ndarray]:
    """A low-poly game character as an OBJ with its materials and two textures: the ICT skin decimated to ~1.2k
    vertices and cut into UV charts (every chart's vertices its own, so the file holds dozens of pieces that
    meet only by position), low-poly eyeballs in the sockets, brows and a moustache floating over the skin and a
    hat, with generic names (geometry, not names, must say what each piece is). `warps`: a creature's head
    instead of a person's (`warped_space`). Returns the OBJ's path and the 51 landmark points `(51,3)` of the
    decimated skin (the landmarks published with the character)."""
    import cv2
    from scipy.cluster.vq import kmeans2

    from rgbd_retarget.keyshapes.method.gradients import vertex_normals
    import trimesh

    from rgbd_retarget.keyshapes.landmarks import dlib
    from rgbd_retarget.keyshapes.method.parts import sphere_centre
    from rgbd_retarget.keyshapes.truth.variants import remeshed, skin_avatar

    skin, _ = remeshed(skin_avatar(ict), 1 / 8)
    move = warped_space(skin.neutral, skin.landmark_positions(), warps)
    v, f = move(skin.neutral), skin.faces
    points = skin.landmark_positions(v)
    normals = vertex_normals(v, f)
    centres = v[f].mean(axis=1)
    _, chart = kmeans2(centres, 40, seed=7, minit="++")
    pieces = []  # (material, vertices, faces, uv per vertex)
    for c in np.unique(chart):
        used, faces = np.unique(f[chart == c], return_inverse=True)
        uv = (v[used, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0)
        pieces.append(("skin", v[used], faces.reshape(-1, 3), uv))

    def over(ids, radius, lift):
        line = points[[dlib(i) for i in ids]]
        d = np.min(np.linalg.norm(centres[:, None] - line[None], axis=2), axis=1)
        used, faces = np.unique(f[d < radius], return_inverse=True)
        return v[used] + lift * normals[used], faces.reshape(-1, 3)

    for ids in ((17, 18, 19, 20, 21), (22, 23, 24, 25, 26)):
        bv, bf = over(ids, 0.006, 0.003)
        pieces.append(("gear", bv, bf, np.full((len(bv), 2), 0.25)))
    mv, mf = over((31, 32, 33, 34, 35), 0.009, 0.004)
    mv = mv - [0, 0.006, 0]  # under the nose, over the upper lip
    pieces.append(("gear", mv, mf, np.full((len(mv), 2), 0.25)))
    for name in ("eyeball_left", "eyeball_right"):  # where ICT's are, as low-poly spheres
        eye = ict.neutral[ict.vertex_part == ict.part_names.index(name)]
        centre = sphere_centre(eye)
        radius = np.median(np.linalg.norm(eye - centre, axis=1))
        ball = trimesh.creation.icosphere(subdivisions=2, radius=radius)
        pieces.append(("eyes", move(ball.vertices + centre), ball.faces, ball.vertices[:, :2] / (2 * radius) + 0.5))
    top = v[:, 1].max()
    hat = trimesh.creation.cylinder(radius=0.1, height=0.06, sections=12)
    hat.vertices = hat.vertices[:, [0, 2, 1]] + [v[:, 0].mean(), top + 0.005, v[:, 2].mean() - 0.01]
    hat.faces = hat.faces[:, ::-1]
    pieces.append(("gear", hat.vertices, hat.faces, np.full((len(hat.vertices), 2), 0.75)))
    lines, vt, offset = ["mtllib character.mtl"], [], 1
    for k, (material, pv, pf, uv) in enumerate(pieces):
        lines.append(f"o Object.{k:03d}")
        lines.append(f"usemtl {material}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in pv]
        lines += [f"vt {a:.5f} {b:.5f}" for a, b in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in pf + offset]
        offset += len(pv)
    folder = Path(folder)
    (folder / "character.obj").write_text("\n".join(lines) + "\n")
    (folder / "character.mtl").write_text("".join(f"newmtl {m}\nKd 1 1 1\nmap_Kd {m}.png\n\n"
                                                  for m in ("skin", "gear", "eyes")))
    for m, colour in (("skin", (120, 160, 215)), ("gear", (40, 60, 90)), ("eyes", (235, 235, 235))):
        image = np.zeros((32, 32, 3), np.uint8) + np.array(colour, np.uint8)
        cv2.imwrite(str(folder / f"{m}.png"), image)
    return folder / "character.obj", points


def _joined(pieces):
    """One primitive of several pieces `[(v, f), ...]`."""
    offsets = np.cumsum([0] + [len(v) for v, _ in pieces])
    return np.concatenate([v for v, _ in pieces]), np.concatenate([f + o for (_, f), o in zip(pieces, offsets)])


def _seamed(v, f):
    """A cylindrical UV map of a head, cut down the back as exporters cut it: the vertices of faces across the
    cut are copied (the copies carry u + 1), so the skin is one piece in space and two edges in its UVs. The
    face indices do not change (landmark files still name the same faces). (vertices, faces, uv)."""
    centre = v.mean(axis=0)
    u = np.arctan2(v[:, 0] - centre[0], v[:, 2] - centre[2]) / (2 * np.pi) + 0.5  # 0 and 1 meet at the back
    across = np.ptp(u[f], axis=1) > 0.5
    low = np.unique(f[across][u[f[across]] < 0.5])
    copy = np.full(len(v), -1)
    copy[low] = len(v) + np.arange(len(low))
    f = f.copy()
    rows = np.flatnonzero(across)
    corner = f[rows]
    f[rows] = np.where(u[corner] < 0.5, copy[corner], corner)
    uv_u = np.r_[u, u[low] + 1.0]
    height = np.r_[v[:, 1], v[low, 1]]
    uv = np.stack([uv_u / 2, (height - height.min()) / np.ptp(height)], axis=1)
    return np.r_[v, v[low]], f, uv


def build(ict, folder, kind: str = "glb", head=None, name: str = "avatar"):
    """Write the avatar (`kind`: "glb", "vrm1" or "vrm0") and its landmark file into `folder`; return both
    paths. `head`: (parts, landmarks) as `head_parts` gives them (the default) or `vroid_parts`; a part is (name,
    vertices, faces) or (name, vertices, faces, uv, material extras)."""
    parts, landmarks = head or head_parts(ict)
    parts = [p if len(p) == 5 else (*p, None, {}) for p in parts]
    # VRM 0.x avatars face -z (VRM 1.0 and glTF: +z): the same avatar turned half round about y
    turn = np.diag([-1.0, 1.0, -1.0]) if kind == "vrm0" else np.eye(3)
    sign = -1.0 if kind == "vrm0" else 1.0  # a turn about x, seen from behind, is the opposite turn
    parts = [(part, v @ turn, f, uv, extra) for part, v, f, uv, extra in parts]
    bones = [(bone_name, parent, tuple(np.asarray(at) @ turn)) for bone_name, parent, at in BONES]
    doc = Document({"asset": {"version": "2.0", "generator": "rgbd-retarget tests"}, "scene": 0,
                    "extensionsUsed": [UNKNOWN]}, path="test avatar")
    gltf = doc.json
    bone = {bone_name: i for i, (bone_name, _, _) in enumerate(BONES)}
    nodes = []
    for bone_name, parent, at in bones:
        offset = np.subtract(at, bones[bone[parent]][2]) if parent else np.asarray(at)
        nodes.append({"name": bone_name, "translation": [float(x) for x in offset]})
        if parent:
            nodes[bone[parent]].setdefault("children", []).append(bone[bone_name])
    nodes[bone["neck"]]["rotation"] = _quat_x(sign * NOD)
    bind_world = {bone_name: np.eye(4) for bone_name, _, _ in BONES}
    for bone_name, _, at in bones:
        bind_world[bone_name][:3, 3] = at
    ibm = np.stack([np.linalg.inv(bind_world[bone_name]).T for bone_name, _, _ in BONES]).astype(np.float32)

    images = [_png()]
    gltf["images"] = [{"bufferView": doc._view(images[0]), "mimeType": "image/png", "name": "skin"}]
    gltf["samplers"] = [{"magFilter": 9729, "minFilter": 9729}]
    gltf["textures"] = [{"source": 0, "sampler": 0}]
    gltf["materials"] = []
    for part, _, _, uv, extra in parts:
        pbr = {"baseColorTexture": {"index": 0}} if part == "Skin" or uv is not None else \
            {"baseColorFactor": list(extra.get("colour", COLOURS.get(part, (0.9, 0.9, 0.9, 1))))}
        material = {"name": part, "pbrMetallicRoughness": {**pbr, "metallicFactor": 0.0}}
        if extra.get("mtoon"):
            material["extensions"] = {"VRMC_materials_mtoon": {"specVersion": "1.0", "shadeColorFactor": [0.7, 0.55,
                                                                                                        0.55]}}
            doc.add_extension("VRMC_materials_mtoon")
        gltf["materials"].append(material)
    gltf["materials"].append({"name": "Body", "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.3, 0.6, 1],
                                                                       "metallicFactor": 0.0}})
    primitives = []
    neck_y, head_y = BONES[bone["neck"]][2][1], BONES[bone["head"]][2][1]
    for m, (part, v, f, uv, _) in enumerate(parts):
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
        if part == "Skin" and uv is None:  # a front projection: enough to see the texture ride on the face
            uv = (v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0)
        if uv is not None:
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
            "indices": doc.add_accessor(body_f, "SCALAR", ELEMENT_ARRAY_BUFFER), "material": len(parts)}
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
    path = folder / f"{name}-{kind}{suffix}"
    doc.save(path)
    marks = folder / f"{name}-{kind}.json"
    save_landmarks(marks, landmarks)  # on the skin, the scene's first primitive: its face indices are the scene's
    return path, marks


def validate(*paths) -> list:
    """The Khronos glTF validator's report line for each file (node, from the Makefile's npm install)."""
    done = subprocess.run(["node", str(VALIDATE), *map(str, paths)], capture_output=True, text=True, timeout=120)
    assert done.stdout, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines()]


def _normals(v, f):
    from rgbd_retarget.keyshapes.method.gradients import vertex_normals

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

    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.source.ict import load_ict

    out = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    out.mkdir(parents=True, exist_ok=True)
    for kind in ("glb", "vrm1", "vrm0"):
        print(*build(load_ict(ict_dir()), out, kind))


def corner_charts(v, f) -> np.ndarray:
    """Texture coordinates per face corner `(m,3,2)` as a scanner's per-wedge parametrisation gives them: each
    triangle projected along its normal's main axis into that direction's tile of a 3x2 atlas, so a vertex where
    charts meet has two or three UVs while the mesh stays one piece."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    axis = np.abs(n).argmax(axis=1)
    tile = axis + 3 * (n[np.arange(len(f)), axis] < 0)
    unit = (v - v.min(axis=0)) / np.ptp(v, axis=0)
    others = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # the two coordinates a chart shows
    uv = np.take_along_axis(unit[f], others[:, None, :], axis=2)
    return (uv + np.stack([tile % 3, tile // 3], axis=-1)[:, None, :]) / [3, 2]


def write_meshlab_ply(path, v, f, corner_uv) -> None:
    """An ASCII PLY as MeshLab (VCGLIB) writes a textured scan: each vertex once, texture coordinates per face
    corner (`property list uchar float texcoord`)."""
    lines = ["ply", "format ascii 1.0", "comment VCGLIB generated", f"element vertex {len(v)}", "property float x",
             "property float y", "property float z", f"element face {len(f)}",
             "property list uchar int vertex_indices", "property list uchar float texcoord", "end_header"]
    lines += [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"3 {a} {b} {c} 6 " + " ".join(f"{t:.6f}" for t in uv.ravel()) for (a, b, c), uv in zip(f, corner_uv)]
    Path(path).write_text("\n".join(lines) + "\n")


def write_obj_with_seams(path, v, f, corner_uv) -> None:
    """An OBJ as modellers write a UV-mapped mesh: each position once (`v`), each distinct UV once (`vt`, more of
    them than positions where charts meet), faces naming one of each a corner."""
    uv, index = np.unique(corner_uv.reshape(-1, 2), axis=0, return_inverse=True)
    corners = np.stack([f.ravel() + 1, index.ravel() + 1], axis=1).reshape(-1, 3, 2)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v] + [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += ["f " + " ".join(f"{p}/{t}" for p, t in face) for face in corners]
    Path(path).write_text("\n".join(lines) + "\n")
