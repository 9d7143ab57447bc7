"""Contact sheets: the neutral and every key shape of a rig in a labelled grid (like the paper's figures 6-9),
or two rigs side by side shape by shape."""

from __future__ import annotations

import numpy as np

from keyshapes.landmarks import PARTS, dlib
from keyshapes.model import BlendshapeModel

from .camera import Intrinsics, look_at_model
from .images import label
from .renderer import Renderer


def front_rotation(model: BlendshapeModel) -> np.ndarray:
    """The rotation that turns the model's face toward +z with +y up, from its landmarks: the eyes give x and the
    plane of all 51 points the facing (toward the nose tip, which stands out of it). The identity for a model
    without landmarks (assumed to follow the convention)."""
    if model.landmarks is None:
        return np.eye(3)
    p = model.landmark_positions()
    x = p[PARTS["eye_left"]].mean(axis=0) - p[PARTS["eye_right"]].mean(axis=0)
    x /= np.linalg.norm(x)
    forward = np.linalg.svd(p - p.mean(axis=0))[2][-1]
    if forward @ (p[dlib(30)] - p.mean(axis=0)) < 0:
        forward = -forward
    forward -= (forward @ x) * x
    forward /= np.linalg.norm(forward)
    return np.stack([x, np.cross(forward, x), forward])


def shape_tiles(ctx, model: BlendshapeModel, names: list, tile: int = 256, supersample: int = 2) -> list:
    """One labelled `(tile, tile, 3)` picture per name ("neutral" or a key shape), framed on the neutral."""
    import cv2

    k = Intrinsics.from_fov(tile * supersample, tile * supersample, 30.0)
    rot = front_rotation(model)
    # frame the face: the landmarks with room for brows, chin and an open jaw; the whole mesh when there are none
    frame = model.neutral if model.landmarks is None else _face_region(model)
    r, t = look_at_model(frame, k, rot, margin=1.05)
    renderer = Renderer(ctx, model, k)
    out = []
    for name in names:
        weights = {} if name == "neutral" else {name: 1.0}
        renderer.draw(weights, r, t)
        image = cv2.resize(renderer.read_color(), (tile, tile), interpolation=cv2.INTER_AREA)
        out.append(label(image, name))
    return out


def _face_region(model: BlendshapeModel) -> np.ndarray:
    p = model.landmark_positions()
    centre = p.mean(axis=0)
    return centre + 2.0 * (p - centre)


def grid(tiles: list, columns: int) -> np.ndarray:
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for i, t in enumerate(tiles):
        sheet[(i // columns) * h: (i // columns + 1) * h, (i % columns) * w: (i % columns + 1) * w] = t
    return sheet


def contact_sheet(ctx, model: BlendshapeModel, tile: int = 256, columns: int = 8) -> np.ndarray:
    """The neutral and every key shape of `model`."""
    return grid(shape_tiles(ctx, model, ["neutral"] + model.names, tile), columns)


def compare_sheet(ctx, a: BlendshapeModel, b: BlendshapeModel, titles=("A", "B"), tile: int = 224,
                  columns: int = 4) -> np.ndarray:
    """Each shape the two rigs share, `a` beside `b`, each pair under its name."""
    names = ["neutral"] + [n for n in a.names if n in set(b.names)]
    left = shape_tiles(ctx, a, names, tile)
    right = shape_tiles(ctx, b, names, tile)
    pairs = [np.concatenate([label(l_, titles[0], 0.4, "top"), label(r_, titles[1], 0.4, "top")], axis=1)
             for l_, r_ in zip(left, right)]
    return grid(pairs, columns)
