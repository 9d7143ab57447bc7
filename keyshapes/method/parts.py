"""The avatar's parts and how each moves with the face's key shapes (DESIGN.md: parts have kinds).

Parts are the avatar's connected pieces once copies at one position are joined (`welded`): exporters split a
skin along its UV and normal seams, and a seam is not a part. The *skin* is the piece that carries most of the
landmarks and deforms by the transfer. Every other piece gets a kind, from its name where the file names it
(``EyeIris``, ``FaceBrow``) and else from its geometry:

- ``eye_left`` / ``eye_right``: an eyeball (a piece at an eye that a sphere fits) and what sits on its surface
  (an iris, a highlight) turns rigidly about its centre for the ``eyeLook*`` shapes, about the axes of the
  avatar's own eye (an eye that faces sideways turns about its own up axis) and stays put otherwise;
- ``jaw``: the lower teeth, gums and tongue (pieces behind the lips) move rigidly with the source's own jaw,
  carried onto the avatar's mouth (or, for a source without teeth, with the rigid motion that best fits the
  skin under the lower lip), the upper ones (``still``) with the skull;
- ``follow``: anything that touches or floats just over the skin (brows, lashes, an eyeline, a moustache, a
  separate nose, an eye socket, a hat) moves with the closest skin point, so nothing tears where two parts meet;
- ``still``: the rest (a body, a far-off prop, anything much bigger than the head, even where it meets the neck).

Landmarks may lie on the skin and on pieces that follow it: such a landmark is carried to the skin point under
it (`face_parts`), so the registration and the transfer see it where the piece rides. A landmark on an eyeball,
a tooth or something that is not on the face is refused in one line.

ICT's eyeballs do not move in its eyeLook shapes (engines turn them as bones); ARKit's eyeLook shapes do turn
them, by an amount Apple does not state. `EYE_LOOK_DEGREES` is the turn at weight 1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import NAMES, PARTS, Landmarks, dlib

from .closest import Surface, barycentric
from .gradients import polar_rotation, vertex_components

EYE_LOOK_DEGREES = {"Up": 25.0, "Down": 30.0, "In": 30.0, "Out": 30.0}
# Name hints, tried in order: a brow, lash or eyeline named after the eye is not an eyeball, a mouth socket is
# skin; VRoid prefixes every face part with "Face", so the generic words come last.
HINTS = [
    ("follow", re.compile(r"lash|brow|beard|mustache|moustache|eyeline|eye_line|liner|occlusion|lacrimal|tear|"
                          r"blend|socket")),
    ("eye", re.compile(r"eye|iris|sclera|cornea|pupil|highlight")),
    ("teeth", re.compile(r"teeth|tooth|tongue|gum|jaw|mouth")),
    ("follow", re.compile(r"hair|skin|face|head")),
]
NAMED_KINDS = ("eye", "teeth", "follow", "still")  # what a user may call a part (`piece_kinds`' `named`)
TOUCH = 0.3  # eye widths: a piece this close to the skin follows it
WELD = 1e-6  # of the avatar's size: copies of a vertex an exporter wrote at one position
SPHERE = 0.05  # most of an eyeball's vertices lie within this fraction of its radius from the fitted sphere
ON_EYE = 1.15  # an iris, a highlight or a lens lies within this multiple of an eyeball's radius from its centre


def welded(vertices: np.ndarray, faces: np.ndarray, part: np.ndarray | None = None) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh with the copies of a vertex at one position (within `WELD` of its size) in one part (`part`
    `(n,)`, by default all one) joined: vertices `(u,3)` (each position's first copy), faces `(m,3)` on them
    (same order, so face indices keep their meaning), and the index `(n,)` of every original vertex's welded
    one. Parts the file keeps apart stay apart where they touch: ICT's lashes share positions with its lids."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(vertices)
    size = float(np.linalg.norm(np.ptp(vertices, axis=0))) if n else 0.0
    pairs = np.zeros((0, 2), int)
    if n:  # an unbalanced tree builds faster (a third, at 714k, ad hoc) and finds the same pairs
        pairs = cKDTree(vertices, balanced_tree=False, compact_nodes=False).query_pairs(WELD * size,
                                                                                        output_type="ndarray")
    if part is not None:
        pairs = pairs[part[pairs[:, 0]] == part[pairs[:, 1]]]
    label = connected_components(sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)),
                                 directed=False)[1]
    first = np.full(label.max() + 1 if n else 0, n)
    np.minimum.at(first, label, np.arange(n))
    keep, index = np.unique(first[label], return_inverse=True)
    return vertices[keep], index[faces], index


def welded_model(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`model` (a `BlendshapeModel`) `welded` within its parts: vertices `(u,3)`, faces `(m,3)`, the index `(n,)`
    of every original vertex's welded one, and each welded vertex's part `(u,)`."""
    vertices, faces, index = welded(model.neutral, model.faces, model.vertex_part)
    part = np.zeros(len(vertices), dtype=model.vertex_part.dtype)
    part[index] = model.vertex_part
    return vertices, faces, index, part


def face_frame(points: np.ndarray) -> np.ndarray:
    """Rows x (the subject's left), y (up), z (forward) of the face from its 51 landmarks."""
    x = points[PARTS["eye_left"]].mean(axis=0) - points[PARTS["eye_right"]].mean(axis=0)
    x /= np.linalg.norm(x)
    up = points[dlib(27)] - points[dlib(57)]
    y = up - (up @ x) * x
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)])


def piece_kinds(vertices: np.ndarray, faces: np.ndarray, label: np.ndarray, skin: np.ndarray, points: np.ndarray,
                part_names: list, vertex_part: np.ndarray, named: dict | None = None) -> dict:
    """Each connected piece's kind, ``{label: kind}`` for the pieces (`label` `(n,)`, `gradients.vertex_components`)
    off the skin (bool `(n,)`), kind one of "eye_left", "eye_right", "teeth", "follow", "still", by the piece's
    part name (`named` maps part names to one of `NAMED_KINDS` and overrides the name's hint), else by where it
    sits near the 51 landmark `points`."""
    kinds = {}
    if skin.all():
        return kinds
    eyes = {side: points[PARTS[f"eye_{side}"]] for side in ("left", "right")}
    eye_width = np.mean([np.linalg.norm(e[0] - e[3]) for e in eyes.values()])
    frame, mouth = face_frame(points), points[PARTS["mouth"]]
    surface = Surface(vertices, faces[skin[faces].all(axis=1)])
    head_size = np.linalg.norm(np.ptp(vertices[skin], axis=0))
    balls, undecided = {}, []
    for c in np.unique(label[~skin]):
        idx = np.flatnonzero(label == c)
        name = part_names[np.bincount(vertex_part[idx]).argmax()]
        hint = (named or {}).get(name) or next((k for k, pattern in HINTS if pattern.search(name.lower())), None)
        kinds[c] = "still"
        if hint == "still" or hint is None and np.linalg.norm(np.ptp(vertices[idx], axis=0)) > 1.5 * head_size:
            continue
        centre = vertices[idx].mean(axis=0)
        side = min(eyes, key=lambda s: np.linalg.norm(centre - eyes[s].mean(axis=0)))
        at_eye = np.linalg.norm(centre - eyes[side].mean(axis=0)) < 0.8 * eye_width and \
            np.linalg.norm(vertices[idx] - centre, axis=1).max() < 1.2 * eye_width
        rel = (centre - mouth.mean(axis=0)) @ frame.T
        in_mouth = abs(rel[0]) < np.ptp(mouth @ frame[0]) and abs(rel[1]) < np.ptp(mouth @ frame[1]) and rel[2] < 0
        gap = np.linalg.norm(surface.closest(vertices[idx])[0] - vertices[idx], axis=1).min()
        ball = _sphere(vertices[idx]) if at_eye and len(idx) >= 8 else None
        is_ball = ball is not None and 0.15 * eye_width < ball[1] < 1.5 * eye_width
        if is_ball:
            balls[c] = (side, *ball)
        if at_eye and (hint == "eye" or hint is None and is_ball and gap > 0):
            kinds[c] = f"eye_{side}"
        elif hint == "teeth" or hint is None and in_mouth:
            kinds[c] = "teeth"
        elif hint == "follow":
            kinds[c] = "follow"
        elif hint is None and at_eye:
            undecided.append((idx, c, gap))
        elif gap < TOUCH * eye_width:
            kinds[c] = "follow"
    for idx, c, gap in undecided:
        # an iris or a highlight sits on an eyeball's surface, a lens inside it; a lash or an eyeline on the lid,
        # farther out
        on = [s for b, (s, centre, radius) in balls.items() if kinds[b].startswith("eye") and
              np.linalg.norm(vertices[idx] - centre, axis=1).max() <= ON_EYE * radius]
        kinds[c] = f"eye_{on[0]}" if on else "follow" if gap < TOUCH * eye_width else "still"
    return kinds


def _sphere(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the sphere that most of `points` lie on (within `SPHERE` of its radius), or None.
    Fitted twice, the second time to the points near the first fit: a cornea bulges out of an eyeball's sphere."""
    centre = sphere_centre(points)
    for _ in range(2):
        r = np.linalg.norm(points - centre, axis=1)
        near = np.abs(r - np.median(r)) <= SPHERE * np.median(r)
        if near.mean() < 0.6 or near.sum() < 8:
            return None
        centre = sphere_centre(points[near])
    r = np.linalg.norm(points - centre, axis=1)
    radius = float(np.median(r))
    return (centre, radius) if (np.abs(r - radius) <= SPHERE * radius).mean() >= 0.6 else None


def _vertex_kinds(vertices: np.ndarray, skin: np.ndarray, points: np.ndarray, label: np.ndarray,
                  kinds: dict) -> np.ndarray:
    """The kind ("skin", "eye_left", "eye_right", "jaw", "follow" or "still") of every vertex `(n,)` from the
    pieces' `piece_kinds`, the teeth split into those that move with the jaw and those that stay with the skull."""
    kind = np.full(len(vertices), "still", dtype=object)
    kind[skin] = "skin"
    mouth_pieces = []
    for c, k in kinds.items():
        idx = np.flatnonzero(label == c)
        if k == "teeth":
            mouth_pieces.append(idx)
        else:
            kind[idx] = k
    if mouth_pieces:
        frame, mouth = face_frame(points), points[PARTS["mouth"]]
        lip_line = (points[dlib(62)] + points[dlib(66)]) / 2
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


@dataclass
class FaceParts:
    """What `face_parts` finds: every vertex's kind `(n,)` and connected piece `(n,)`, and the landmarks carried
    onto the skin."""

    kind: np.ndarray
    piece: np.ndarray
    landmarks: Landmarks

    @property
    def skin(self) -> np.ndarray:
        return self.kind == "skin"


WHY = {"eye_left": "an eyeball, which turns rigidly", "eye_right": "an eyeball, which turns rigidly",
       "teeth": "teeth or a tongue, which move with the jaw",
       "still": "not on the face (it neither touches nor floats over the skin)"}


def face_parts(vertices: np.ndarray, faces: np.ndarray, landmarks: Landmarks, part_names: list,
               vertex_part: np.ndarray, named: dict | None = None, refuse: bool = True) -> FaceParts:
    """The skin (the piece with most of the landmarks), every vertex's kind (`piece_kinds`) and the landmarks on
    the skin: those on a piece that follows it (a brow strip, an eyeline, a moustache) carried to the closest skin
    point. Welded meshes (`welded`) in, `(n,3)` and `(m,3)`. With `refuse`, landmarks on any other piece (an
    eyeball, a tooth, a hat far from the face) are one line naming them; without, they stay where they are."""
    label = vertex_components(faces, len(vertices))
    on = label[faces[landmarks.face, 0]]
    values, counts = np.unique(on, return_counts=True)
    skin = label == values[np.argmax(counts)]
    points = landmarks.positions(vertices, faces)
    kinds = piece_kinds(vertices, faces, label, skin, points, part_names, vertex_part, named)
    kind = _vertex_kinds(vertices, skin, points, label, kinds)
    off = ~skin[faces[landmarks.face, 0]]
    bad = {}
    for i in np.flatnonzero(off):
        k = kinds[label[faces[landmarks.face[i], 0]]]
        if k != "follow":
            name = part_names[vertex_part[faces[landmarks.face[i], 0]]]
            bad.setdefault((name, WHY[k]), []).append(NAMES[i])
    if bad and refuse:
        (name, why), which = next(iter(bad.items()))
        more = sum(len(v) for v in bad.values()) - len(which)
        raise InputError(f"{len(which)} landmark{'s' * (len(which) > 1)} ({'; '.join(which[:3])}"
                         f"{', ...' if len(which) > 3 else ''}) lie on the part {name!r}, {why}"
                         f"{f', and {more} more on other such parts' if more else ''}; put them on the face's skin "
                         "or on what rides on it (retarget landmarks pick AVATAR --from FILE)")
    carried = off & np.array([kinds.get(label[faces[f, 0]]) == "follow" for f in landmarks.face])
    marks = Landmarks(landmarks.face.copy(), landmarks.bary.copy(), landmarks.vertex.copy())
    if carried.any():
        skin_faces = np.flatnonzero(skin[faces].all(axis=1))
        q, f = Surface(vertices, faces[skin_faces]).closest(points[carried])
        marks.face[carried] = skin_faces[f]
        marks.bary[carried] = barycentric(q, vertices[faces[skin_faces[f]]])
        marks.vertex[carried] = -1
    return FaceParts(kind, label, marks)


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
    """The rigid motion of `model`'s own jaw (its lower teeth, gums and tongue, found as in `face_parts`) in each
    key shape, ``x -> R x + t``: rotations `(k,3,3)`, translations `(k,3)`; None if it has none. ICT's jawOpen
    turns it 29°."""
    kind = face_parts(model.neutral, model.faces, model.landmarks, model.part_names, model.vertex_part).kind
    jaw = np.flatnonzero(kind == "jaw")
    if len(jaw) < 3:
        return None
    rest = model.neutral[jaw]
    fits = [_rigid(rest, rest + d[jaw]) for d in model.deltas]
    return np.stack([r for r, _ in fits]), np.stack([t for _, t in fits])


def carried_jaw(jaw, source_landmarks: np.ndarray, mouth: np.ndarray, points: np.ndarray):
    """The source jaw's rigid motion ``x -> R x + t`` (`jaw_motion`, or None) carried onto the avatar's mouth, whose
    part map is `mouth` (3x3, `landmark_motion.part_maps`) and whose landmark positions are `points` (51,3): the
    rotation turned into the avatar's frame, the motion of each point taken from the source point the mouth's map
    puts there. Rotations `(k,3,3)` and translations `(k,3)`, or None; exact on the source itself."""
    if jaw is None:
        return None
    r, t = jaw
    q = polar_rotation(mouth)
    c_s, c_a = source_landmarks[PARTS["mouth"]].mean(axis=0), points[PARTS["mouth"]].mean(axis=0)
    turned = q @ r @ q.T
    # x' = Q R Qᵀ (x − c_a) + c_a + M (R c_s + t − c_s)
    shift = c_a + (c_s @ np.transpose(r, (0, 2, 1)) + t - c_s) @ mouth.T
    return turned, shift - c_a @ np.transpose(turned, (0, 2, 1))
