"""Rigs as GLB: one mesh, one primitive, key shapes as morph targets named in ``mesh.extras.targetNames``
(the convention Blender and three.js read). Landmarks ride along in ``mesh.extras.retarget_landmarks``; a
texture is embedded as PNG, the base colour of the primitive's material.

glTF's texture coordinates start at the image's top-left (v down); the model's follow OpenGL (v up, as
trimesh reads OBJ and PLY), so v is flipped on the way out and back.

Positions and deltas are float32, as glTF requires, so a rig round-trips bit-for-bit within float32.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError
from .landmarks import parse_landmarks
from .model import BlendshapeModel

_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def save_glb(path, model: BlendshapeModel) -> None:
    """Write `model` as a GLB with morph targets (atomically)."""
    import pygltflib as g

    model.check_finite(str(path))
    blobs, views, accessors = [], [], []

    def add(array, target, kind, with_bounds=False):
        data = np.ascontiguousarray(array)
        offset = sum(len(b) for b in blobs)
        blob = data.tobytes()
        blobs.append(blob + b"\0" * (-len(blob) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(blob), target=target))
        acc = g.Accessor(
            bufferView=len(views) - 1, componentType=_FLOAT if data.dtype == np.float32 else _UINT32,
            count=len(data) if data.ndim > 1 else data.size, type=kind,
        )
        if with_bounds:  # glTF requires min/max on POSITION accessors
            acc.min = data.min(axis=0).astype(float).tolist()
            acc.max = data.max(axis=0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    attributes = g.Attributes(POSITION=add(model.neutral.astype(np.float32), _ARRAY_BUFFER, "VEC3", True))
    if model.uv is not None:
        attributes.TEXCOORD_0 = add((model.uv * [1, -1] + [0, 1]).astype(np.float32), _ARRAY_BUFFER, "VEC2")
    indices = add(model.faces.astype(np.uint32).ravel(), _ELEMENT_ARRAY_BUFFER, "SCALAR")
    targets = [
        g.Attributes(POSITION=add(d.astype(np.float32), _ARRAY_BUFFER, "VEC3", True)) for d in model.deltas
    ]
    extras = {"targetNames": list(model.names)}
    if model.landmarks is not None:
        extras["retarget_landmarks"] = model.landmarks.to_json()
    materials, images, textures = [], [], []
    if model.texture is not None and model.uv is not None:
        import cv2

        channels = model.texture.shape[2] if model.texture.ndim == 3 else 1
        bgr = cv2.cvtColor(model.texture, cv2.COLOR_RGBA2BGRA if channels == 4 else cv2.COLOR_RGB2BGR)
        png = cv2.imencode(".png", bgr)[1].tobytes()
        offset = sum(len(b) for b in blobs)
        blobs.append(png + b"\0" * (-len(png) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(png)))
        images.append(g.Image(bufferView=len(views) - 1, mimeType="image/png"))
        textures.append(g.Texture(source=0))
        materials.append(g.Material(pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0), metallicFactor=0.0, roughnessFactor=0.8)))
    mesh = g.Mesh(
        primitives=[g.Primitive(attributes=attributes, indices=indices, targets=targets or None,
                                material=0 if materials else None)],
        weights=[0.0] * model.n_shapes or None,
        extras=extras,
    )
    binary = b"".join(blobs)
    gltf = g.GLTF2(
        scene=0, scenes=[g.Scene(nodes=[0])], nodes=[g.Node(mesh=0, name="avatar")], meshes=[mesh],
        buffers=[g.Buffer(byteLength=len(binary))], bufferViews=views, accessors=accessors,
        materials=materials, images=images, textures=textures,
        asset=g.Asset(generator="rgbd-retarget", version="2.0"),
    )
    gltf.set_binary_blob(binary)
    with atomic_path(path) as tmp:
        gltf.save_binary(str(tmp))


def load_glb(path) -> BlendshapeModel:
    """Read a GLB/glTF rig: the first mesh primitive and its morph targets."""
    import pygltflib as g

    path = Path(path)
    try:
        gltf = g.GLTF2().load(str(path))
    except Exception as exc:
        raise InputError(f"{path}: cannot read as glTF ({exc.__class__.__name__})") from None
    if gltf is None or not gltf.meshes:
        raise InputError(f"{path}: the file holds no mesh")
    blob = gltf.binary_blob()
    mesh = gltf.meshes[0]
    prim = mesh.primitives[0]

    def read(index):
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc.componentType]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc.type]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        return np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start).reshape(acc.count, width)

    neutral = read(prim.attributes.POSITION).astype(np.float64)
    faces = read(prim.indices).reshape(-1, 3).astype(np.int64)
    targets = prim.targets or []
    deltas = np.stack([read(t["POSITION"] if isinstance(t, dict) else t.POSITION) for t in targets]) \
        if targets else np.zeros((0, len(neutral), 3))
    extras = mesh.extras or {}
    names = list(extras.get("targetNames") or [f"shape{i}" for i in range(len(deltas))])
    uv = read(prim.attributes.TEXCOORD_0).astype(np.float64) * [1, -1] + [0, 1] \
        if prim.attributes.TEXCOORD_0 is not None else None
    texture = _base_color(gltf, prim, blob)
    landmarks = None
    if "retarget_landmarks" in extras:
        import json

        landmarks = parse_landmarks(json.dumps(extras["retarget_landmarks"]), faces, str(path))
    return BlendshapeModel(neutral, faces, deltas.astype(np.float64), names, landmarks=landmarks, uv=uv,
                           texture=texture)


def _base_color(gltf, prim, blob) -> np.ndarray | None:
    """The primitive's embedded base-colour image as RGB(A) `(h, w, c)` uint8, or None."""
    import cv2

    try:
        tex = gltf.materials[prim.material].pbrMetallicRoughness.baseColorTexture
        image = gltf.images[gltf.textures[tex.index].source]
        view = gltf.bufferViews[image.bufferView]
    except (TypeError, AttributeError, IndexError):
        return None
    start = view.byteOffset or 0
    data = np.frombuffer(blob, dtype=np.uint8, count=view.byteLength, offset=start)
    decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if decoded is None:
        return None
    if decoded.ndim == 2:
        return cv2.cvtColor(decoded, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(decoded, cv2.COLOR_BGRA2RGBA if decoded.shape[2] == 4 else cv2.COLOR_BGR2RGB)

