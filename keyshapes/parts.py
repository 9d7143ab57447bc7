"""The avatar's other parts and how each moves with the face's key shapes (DESIGN.md: parts have kinds).

The skin (the part that carries the landmarks) deforms by the transfer. Every other connected piece gets a kind,
from its name where the file names it and else from where it sits:

- ``eye_left`` / ``eye_right``: an eyeball turns rigidly about its centre for the ``eyeLook*`` shapes, about the
  axes of the avatar's own eye (an eye that faces sideways turns about its own up axis) and stays put otherwise;
- ``jaw``: the lower teeth, gums and tongue move rigidly with the source's own jaw, carried onto the avatar's
  mouth (or, for a source without teeth, with the rigid motion that best fits the skin under the lower lip),
  the upper ones (``still``) with the skull;
- ``follow``: anything that touches or nearly touches the skin (lashes, brows, a beard, an eye socket, a hat)
  moves with the closest skin point, so nothing tears where two parts meet;
- ``still``: the rest (a body, a far-off prop, anything much bigger than the head, even where it meets the neck).

ICT's eyeballs do not move in its eyeLook shapes (engines turn them as bones); ARKit's eyeLook shapes do turn
them, by an amount Apple does not state. `EYE_LOOK_DEGREES` is the turn at weight 1.
"""

from __future__ import annotations

import re

import numpy as np

from .closest import Surface, barycentric
from .gradients import polar_rotation, vertex_components
from .landmarks import PARTS, dlib

EYE_LOOK_DEGREES = {"Up": 25.0, "Down": 30.0, "In": 30.0, "Out": 30.0}
# Name hints, tried in order: a brow or lash named after the eye is not an eyeball.
HINTS = [
    ("follow", re.compile(r"lash|brow|beard|mustache|moustache|hair|occlusion|lacrimal|tear|blend|socket|skin|face")),
    ("eye", re.compile(r"eye|iris|sclera|cornea|pupil")),
    ("teeth", re.compile(r"teeth|tooth|tongue|gum|jaw")),
]
NAMED_KINDS = ("eye", "teeth", "follow", "still")  # what a user may call a part (`part_kinds`' `named`)
TOUCH = 0.3  # eye widths: a piece this close to the skin follows it


def face_frame(points: np.ndarray) -> np.ndarray:
    """Rows x (the subject's left), y (up), z (forward) of the face from its 51 landmarks."""
    x = points[PARTS["eye_left"]].mean(axis=0) - points[PARTS["eye_right"]].mean(axis=0)
    x /= np.linalg.norm(x)
    up = points[dlib(27)] - points[dlib(57)]
    y = up - (up @ x) * x
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)])


def part_kinds(vertices: np.ndarray, faces: np.ndarray, skin: np.ndarray, points: np.ndarray,
               part_names: list, vertex_part: np.ndarray, named: dict | None = None) -> np.ndarray:
    """The kind ("skin", "eye_left", "eye_right", "jaw", "follow" or "still") of every vertex `(n,)`: "skin" on the vertices `skin` (bool `(n,)`), and for
    each other connected piece by its part name, else by where it sits near the 51 landmark `points`. `named` maps
    part names to a kind hint ("eye", "teeth", "follow", "still") that overrides the name's."""
    n = len(vertices)
    kind = np.full(n, "still", dtype=object)
    kind[skin] = "skin"
    if skin.all():
        return kind
    frame = face_frame(points)
    eyes = {side: points[PARTS[f"eye_{side}"]] for side in ("left", "right")}
    eye_width = np.mean([np.linalg.norm(e[0] - e[3]) for e in eyes.values()])
    mouth = points[PARTS["mouth"]]
    lip_line = (points[dlib(62)] + points[dlib(66)]) / 2
    surface = Surface(vertices, faces[skin[faces].all(axis=1)])
    label = vertex_components(faces, n)
    head_size = np.linalg.norm(np.ptp(vertices[skin], axis=0))
    mouth_pieces = []
    for c in np.unique(label[~skin]):
        idx = np.flatnonzero((label == c) & ~skin)
        if len(idx) == 0:
            continue
        name = part_names[np.bincount(vertex_part[idx]).argmax()]
        hint = (named or {}).get(name) or next((k for k, pattern in HINTS if pattern.search(name.lower())), None)
        if hint == "still" or hint is None and np.linalg.norm(np.ptp(vertices[idx], axis=0)) > 1.5 * head_size:
            continue
        centre = vertices[idx].mean(axis=0)
        near_eye = min(eyes, key=lambda s: np.linalg.norm(centre - eyes[s].mean(axis=0)))
        at_eye = np.linalg.norm(centre - eyes[near_eye].mean(axis=0)) < 0.8 * eye_width
        compact = np.linalg.norm(vertices[idx] - centre, axis=1).max() < 1.2 * eye_width
        rel = (centre - mouth.mean(axis=0)) @ frame.T
        in_mouth = abs(rel[0]) < np.ptp(mouth @ frame[0]) and abs(rel[1]) < np.ptp(mouth @ frame[1]) and rel[2] < 0
        gap = np.linalg.norm(surface.closest(vertices[idx])[0] - vertices[idx], axis=1).min()
        if hint == "eye" and at_eye and compact or hint is None and at_eye and compact and gap > 0:
            kind[idx] = f"eye_{near_eye}"
        elif hint == "teeth" or hint is None and in_mouth:
            mouth_pieces.append(idx)
        elif hint == "follow" or gap < TOUCH * eye_width:
            kind[idx] = "follow"
    if mouth_pieces:
        width = np.ptp(mouth @ frame[0])
        teeth = [vertices[i].mean(axis=0) for i in mouth_pieces if np.ptp(vertices[i] @ frame[0]) < 0.5 * width]
        point, normal = _bite_plane(np.array(teeth).reshape(-1, 3), lip_line, frame)
        for idx in mouth_pieces:
            # a tooth goes whole to the side its bulk is on; a mesh of both gums and the tongue, which spans the
            # bite, is split vertex by vertex
            below = (vertices[idx] - point) @ normal < 0
            if min(below.mean(), 1 - below.mean()) < 0.2:
                below[:] = below.mean() > 0.5
            kind[idx] = np.where(below, "jaw", "still")
    return kind


def _bite_plane(centres: np.ndarray, lip_line: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A point and the up normal of the plane between the upper and lower teeth, from the centres `(p,3)` of the
    small pieces in the mouth (single teeth): the normal turned about the face's x axis by the tilt (within ±25°)
    whose projection leaves the widest gap with at least a quarter of the pieces on either side, the plane
    through that gap's middle. The bite rises toward the molars: the level plane through the lips puts ICT's
    back lower molars with the upper teeth. Fewer than four pieces: the level plane through the lips."""
    point, normal = lip_line, frame[1]
    if len(centres) < 4:
        return point, normal
    c = np.asarray(centres) - lip_line
    least = max(1, len(c) // 4)
    best = -np.inf
    for tilt in np.radians(np.arange(-25, 26, 1)):
        n = np.cos(tilt) * frame[1] + np.sin(tilt) * frame[2]
        h = np.sort(c @ n)
        gaps = np.diff(h)[least - 1: len(h) - least]
        if len(gaps) and gaps.max() > best:
            i = least - 1 + int(np.argmax(gaps))
            best, point, normal = gaps.max(), lip_line + 0.5 * (h[i] + h[i + 1]) * n, n
    return point, normal


def _rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation R and translation t with ``b ≈ a Rᵀ + t`` (Kabsch)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    r = polar_rotation((b - cb).T @ (a - ca))
    return r, cb - ca @ r.T


def _turn(axis: np.ndarray, degrees: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()


def part_motion(vertices: np.ndarray, faces: np.ndarray, kind: np.ndarray, skin_deltas: np.ndarray, names: list,
                points: np.ndarray, eye_frames: dict, jaw: tuple | None = None) -> np.ndarray:
    """Deltas `(k, n, 3)` of every vertex: `skin_deltas` `(k, n, 3)` (zero off the skin) completed for the other
    kinds. `eye_frames[side]` `(3,3)` rows: the avatar eye's x, y, z axes (z the way it looks). `jaw`: the
    jaw's rigid motion in each shape, rotations `(k,3,3)` and translations `(k,3)` (``x -> R x + t``), where the
    source has a jaw to measure it on (`jaw_motion`); without, the rigid motion that best fits the chin's skin
    (which stretches, so it turns less than the bone)."""
    out = skin_deltas.copy()
    skin = kind == "skin"
    skin_faces = faces[skin[faces].all(axis=1)]
    follow = np.flatnonzero(kind == "follow")
    if len(follow):
        q, f = Surface(vertices, skin_faces).closest(vertices[follow])
        bary = barycentric(q, vertices[skin_faces[f]])
        out[:, follow] = np.einsum("vj,kvjc->kvc", bary, skin_deltas[:, skin_faces[f]])
    lower = np.flatnonzero(kind == "jaw")
    if len(lower):
        chin = _chin(vertices, skin, points)
        for i in range(len(names)):
            if jaw is None:
                r, t = _rigid(vertices[chin], vertices[chin] + skin_deltas[i, chin])
            else:
                r, t = jaw[0][i], jaw[1][i]
            out[i, lower] = vertices[lower] @ r.T + t - vertices[lower]
    for side in ("left", "right"):
        eye = np.flatnonzero(kind == f"eye_{side}")
        if len(eye):
            out[:, eye] = eye_turns(vertices[eye], names, eye_frames[side], side)
    return out


def eye_turns(eyeball: np.ndarray, names: list, frame: np.ndarray, side: str,
              centre: np.ndarray | None = None) -> np.ndarray:
    """Deltas `(k, m, 3)` of `m` eyeball points in each of the shapes `names`: a rigid turn about `centre` (by
    default the centre of the sphere through them) by `EYE_LOOK_DEGREES` for the eyeLook shapes of its `side`
    ("left" or "right"), nothing for the others. `frame` `(3,3)` rows: the eye's x, y, z axes (z the way it
    looks)."""
    out = np.zeros((len(names), len(eyeball), 3))
    centre = sphere_centre(eyeball) if centre is None else centre
    x, y, _ = frame
    suffix = "_L" if side == "left" else "_R"
    # right-handed turns that take the gaze z up, down, and out (the subject's left eye looks out toward +x)
    turns = {"Up": (x, -1), "Down": (x, 1), "Out": (y, 1 if side == "left" else -1),
             "In": (y, -1 if side == "left" else 1)}
    for i, name in enumerate(names):
        if name.startswith("eyeLook") and name.endswith(suffix):
            direction = name[len("eyeLook"):-2]
            axis, sign = turns[direction]
            r = _turn(axis, sign * EYE_LOOK_DEGREES[direction])
            out[i] = (eyeball - centre) @ r.T + centre - eyeball
    return out


def sphere_centre(points: np.ndarray) -> np.ndarray:
    """Centre of the least-squares sphere through `points` (``|x|² = 2 c·x + k``, linear in c and k): an eyeball's
    pivot, which the mean of its vertices is not when the iris is meshed more finely than the white."""
    a = np.c_[2 * points, np.ones(len(points))]
    return np.linalg.lstsq(a, (points**2).sum(axis=1), rcond=None)[0][:3]


def _chin(vertices: np.ndarray, skin: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Skin vertices under the lower lip, within the mouth's width: the part of the face the jaw carries."""
    frame = face_frame(points)
    size = np.linalg.norm(points[dlib(33)] - points[dlib(57)])
    width = np.linalg.norm(points[dlib(48)] - points[dlib(54)])
    rel = (vertices - points[dlib(57)]) @ frame.T
    chin = skin & (rel[:, 1] < -0.6 * size) & (rel[:, 1] > -1.6 * size) & (np.abs(rel[:, 0]) < 0.5 * width)
    return np.flatnonzero(chin)


def jaw_motion(model) -> tuple[np.ndarray, np.ndarray] | None:
    """The rigid motion of `model`'s own jaw (its lower teeth, gums and tongue, found as in `part_kinds`) in each
    key shape, ``x -> R x + t``: rotations `(k,3,3)`, translations `(k,3)`; None if it has none. ICT's jawOpen
    turns it 29°."""
    from .pipeline import face_component

    skin = np.zeros(model.n_vertices, dtype=bool)
    skin[np.unique(model.faces[face_component(model)])] = True
    kind = part_kinds(model.neutral, model.faces, skin, model.landmark_positions(), model.part_names,
                      model.vertex_part)
    jaw = np.flatnonzero(kind == "jaw")
    if len(jaw) < 3:
        return None
    rest = model.neutral[jaw]
    fits = [_rigid(rest, rest + d[jaw]) for d in model.deltas]
    return np.stack([r for r, _ in fits]), np.stack([t for _, t in fits])
