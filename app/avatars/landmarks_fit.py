"""`retarget landmarks fit`: the 51 landmarks of any face from a few the user gives (at least the outer eye
corners, the nose tip and the mouth corners), for faces no human-face detector knows (a horse, a goat, a cartoon).

The source face is carried onto the avatar through the given points: the avatar's face, mapped to the source by
the affine map nearest their similarity that takes the given points onto the source's (so a face squashed or
stretched against the source's has its brows and cheeks where the source's stretched so would be), is
registered onto the source surface with the given points pinned (the method's step 2, paper eqs. 10-13, the
given points as its only landmark constraints), and each landmark not given goes to the closest registered point
that faces its way. Where both faces have openings (eyes with eyeballs of their own, a mouth) whose rims the
registration left apart, the rims are pinned onto each other and registered again, and the lid points set
beside their rim as the source's stand to theirs; a closed mouth's inner lips are carried from a little way out on
each lip, not from the source's opening; the nose bridge goes down the snout's ridge (a shortest path on the
surface from between the eyes to the tip); an eye with no opening has its lids as far apart as the source's for
its width, and a closed mouth whose lower lip was carried onto the upper one (a goat's, under its muzzle) has its
lips placed by the crease where they meet; a point far from where the rest of its part (an eye, a brow) puts it
goes there, and is named to check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import NAMES, N_LANDMARKS, PARTS, Landmarks, dlib
from rgbd_retarget.keyshapes.method.align import affine_near
from rgbd_retarget.keyshapes.method.closest import Surface, barycentric
from rgbd_retarget.keyshapes.method.gradients import mean_curvature, vertex_components
from rgbd_retarget.keyshapes.method.parts import welded
from rgbd_retarget.keyshapes.method.proxy import decimated
from rgbd_retarget.keyshapes.method.quality import EYELIDS
from rgbd_retarget.keyshapes.method.registration import register
from rgbd_retarget.keyshapes.model import BlendshapeModel


FIVE = tuple(dlib(i) for i in (36, 45, 30, 48, 54))  # outer eye corners, nose tip, mouth corners
RIM_MISMATCH = 0.1  # an opening's widths between the avatar's registered rim and the source's that call for pins
INNER_LIPS = [dlib(i) for i in (61, 62, 63, 65, 66, 67)]  # the inner lips but their corners...
OUTER_LIPS = [dlib(i) for i in (50, 51, 52, 56, 57, 58)]  # ...and the outer lip's point over or under each
LIP_SHARE = 0.2  # how far out toward its outer lip a closed mouth's inner lip is carried from (`closed_lips`)
# a placed point this far (eye spans) from where the rest of its part puts it is doubted and put there
# (`part_places`): on bench_landmarks' avatars and warps but the goat the placed points stay within 0.13 (the
# hand-placed within 0.22), where the goat's inner eye corners, carried to the back of its head, stand 0.86 and
# 0.98 off
OUT_OF_PART = 0.25
MAX_VERTICES = 40_000  # a bigger face is registered on a decimated stand-in (the pipeline's proxy size)
FACE_REACH = 2.0  # eye spans from the five's middle: a bigger face's piece is cut to this much around it


@dataclass
class FittedLandmarks:
    landmarks: Landmarks
    confidence: np.ndarray   # (51,) in [0, 1]: 1 where given
    given: np.ndarray        # (51,) bool


def doubted(fitted: FittedLandmarks, below: float = 0.3) -> np.ndarray:
    """The placed points whose confidence is under `below` (the CLI and the picker name them to check)."""
    return np.flatnonzero(~fitted.given & (fitted.confidence < below))


def check_given(vertices: np.ndarray, faces: np.ndarray, given: Landmarks, where: str = "given landmarks") -> None:
    """Refuse a partial landmark set the fit cannot start from: one of the five missing, or the corners given
    for the wrong side (the subject's right eye and mouth corner are dlib 36 and 48, on the left as one looks at
    the face). Off-mesh and coincident points are `Landmarks.validate`'s."""
    missing = [NAMES[i] for i in FIVE if not given.given[i]]
    if missing:
        raise InputError(f"{where}: the fit needs at least the outer eye corners, the nose tip and the mouth "
                         f"corners; missing: {', '.join(missing)}")
    p = given.positions(vertices, np.asarray(faces))
    r_eye, l_eye, nose, r_mouth, l_mouth = (p[i] for i in FIVE)
    up = (r_eye + l_eye) / 2 - (r_mouth + l_mouth) / 2
    # forward: where the nose stands out of the corners' plane (a snout, a beak); the surface's normal at the
    # tip where it does not (a flat cartoon face)
    forward = nose - (r_eye + l_eye + r_mouth + l_mouth) / 4
    forward -= (forward @ up) / (up @ up) * up
    if np.linalg.norm(forward) < 0.05 * np.linalg.norm(l_eye - r_eye):
        corners = vertices[faces[given.face[dlib(30)]]]
        forward = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    left = np.cross(up, forward)  # the subject's left: model space +x when +y is up and the face looks at +z
    for (a, b), what in (((36, 45), "eye corners"), ((48, 54), "mouth corners")):
        if (p[dlib(b)] - p[dlib(a)]) @ left < 0:
            raise InputError(f"{where}: the {what} are given for the wrong sides: {NAMES[dlib(a)]} is the "
                             f"subject's right (on the left as you look at the face); swap dlib {a} and {b}")


def fit_landmarks(avatar: BlendshapeModel, source: BlendshapeModel, given: Landmarks,
                  where: str = "given landmarks") -> FittedLandmarks:
    """The 51 landmarks of `avatar` from the `given` ones (a partial `Landmarks`, `given.given` True where
    given, at least `FIVE`); `source`: the model whose landmarks are carried (its matching surface is used)."""
    given.validate(avatar.n_vertices, len(avatar.faces), where, partial=True)
    check_given(avatar.neutral, avatar.faces, given, where)
    mask = given.given
    points = given.positions(avatar.neutral, avatar.faces)  # rows not given are meaningless, and unused
    face = face_of(avatar, given)
    skin = _source_skin(source)
    target = skin.landmark_positions()
    # the registration runs on the face's piece(s), welded at UV seams; a big one (a scan, a bust) cut to the face's
    # neighbourhood, then decimated if still big: decimating a 560k-vertex bust whole took 33 of the fit's 42 s
    v, f, _ = welded(avatar.neutral, avatar.faces[face])
    if len(np.unique(f)) > MAX_VERTICES:
        centre = points[list(FIVE)].mean(axis=0)
        reach = FACE_REACH * np.linalg.norm(points[dlib(36)] - points[dlib(45)])
        f = f[(np.linalg.norm(v[f] - centre, axis=2) < reach).all(axis=1)]
        used, f = np.unique(f, return_inverse=True)
        v, f = v[used], f.reshape(-1, 3)
        if len(v) > MAX_VERTICES:
            v, f = decimated(v, f, MAX_VERTICES)
    used, f = np.unique(f, return_inverse=True)
    v, f = v[used], f.reshape(-1, 3)
    work = Surface(v, f)
    q, on = work.closest(points[mask])
    rows = np.repeat(np.arange(mask.sum()), 3)
    pins = sp.csr_matrix((barycentric(q, v[f[on]]).ravel(), (rows, f[on].ravel())), shape=(mask.sum(), len(v)))
    # an affine first guess, not a similarity: a face squashed or stretched against the source's (a cartoon, a
    # muzzle) has its brows and cheeks where the source's stretched the same way would be; the registration's
    # closest points pull across the surface, never along it, so a similarity's guess left the squashed warp's
    # brows 0.06 eye spans high (its key shapes' error 0.15 against 0.095 from its own landmarks; affine: 0.096)
    aligned = affine_near(points[mask], target[mask]).apply(v)
    source_surface = Surface(skin.neutral, skin.faces)
    target_normals = source_surface.normals[skin.landmarks.face]
    moved = register(aligned, f, pins, target[mask], source_surface, source_surface.mean_edge)
    carried, near = _carried(v, f, moved, target, target_normals)
    pairs = rim_pins(v, f, moved, carried, skin, target, points)
    if pairs:  # pinned as the given points are: held only as firmly as the rest, the rims stayed 9 mm off
        ids = np.concatenate([pair[0] for pair in pairs])
        on_rims = sp.csr_matrix((np.ones(len(ids)), (np.arange(len(ids)), ids)), shape=(len(ids), len(v)))
        moved = register(aligned, f, sp.vstack([pins, on_rims]).tocsr(),
                         np.concatenate([target[mask]] + [pair[1] for pair in pairs]), source_surface,
                         source_surface.mean_edge)
        carried, near = _carried(v, f, moved, target, target_normals)
        carried = lids_beside_rims(carried, v, f, skin, target, points, pairs)
    openings = rims(v, f, carried, True)
    if openings[2] is None:
        carried[INNER_LIPS] = closed_lips(v, f, moved, source_surface, target)
    span = np.linalg.norm(target[dlib(36)] - target[dlib(45)])
    confidence = 0.8 * np.exp(-np.linalg.norm(near - target, axis=1) / (0.1 * span))
    carried[mask] = points[mask]
    carried = along_ridge(work, carried)
    if openings[2] is None:
        carried = lips_by_crease(work, carried, target)
    place, out = part_places(carried, target)
    confidence *= np.exp(-(out / OUT_OF_PART) ** 2)
    # a point far from where its part puts it goes there, still doubted: the goat's inner eye corners, carried to
    # the back of its head (0.81 and 0.99 eye spans off), land 0.11-0.12 off beside its eyes, where a user asked
    # to check them would drag them; the other avatars and warps have no point so far off. Onto the surface at
    # once: the eyes' opening below is measured from the corners' line (from the corners in the air, 0.03 and 0.065
    # eye spans off the goat's face, its blinks left 0.13 / 0.36 of the gap; from them on it, 0.11 / 0.07)
    far = ~mask & (out > OUT_OF_PART)
    carried[far] = work.closest(place[far])[0]
    # an eye with no opening (a scan's, a statue's) has no rim to set how far apart its registered lids stand:
    # the goat's closed up to 0.13 and 0.24 of the eye's width (by hand 0.29 and 0.54, ICT's 0.31), Demosthenes's
    # stood at 0.33-0.36 (by hand 0.25-0.29). Opened as the source's, the blinks from five left 0.24 / 0.55 ->
    # 0.11 / 0.07 of the gap (goat), -0.23 / -0.12 -> -0.09 / -0.09 (Demosthenes, pushed through less)
    for eye, opening in enumerate(openings[:2]):
        if opening is None:
            carried = opened_as_source(carried, target, eye, mask)
    # every point on the user's mesh (the face's pieces); the lids beside a rim (above), never on it: a skin's rim
    # at the eye is the lid's back edge, against the eyeball, where the source's lid points (and a hand) sit on
    # its front edge (moved onto it, as `landmarks auto`'s `lids_on_margins` does, ICT identity 1 squashed lost
    # 0.03 eye spans at the lids and its blinks' error went 0.15 -> 0.65)
    on_face = np.flatnonzero(face)
    q, hit = Surface(avatar.neutral, avatar.faces[on_face]).closest(carried)
    hit = on_face[hit]
    marks = Landmarks(hit, barycentric(q, avatar.neutral[avatar.faces[hit]]), -np.ones(N_LANDMARKS, dtype=np.int64))
    for k in np.flatnonzero(mask):  # the given points stay exactly as given
        marks.face[k], marks.bary[k], marks.vertex[k] = given.face[k], given.bary[k], given.vertex[k]
    confidence[mask] = 1.0
    return FittedLandmarks(marks, confidence, mask.copy())


def rim_pins(v, f, moved, carried, skin, target, points) -> list:
    """Where both faces have an opening (an eye's, eyeballs of their own; the mouth's) and the first registration
    (`moved (n,3)` of the avatar's `v, f`) left the avatar's rim off the source's (eyes bigger, smaller or
    turned), each rim's pins for a second one: [(its vertex ids, their targets on the source's rim (`rim_targets`),
    the source rim's ids, the corner it is walked from)], so the openings' size, shape and facing come from the
    mesh (the big-eyed cartoon's blinks from the fitted landmarks left 0.29 of the gap, 0.04 pinned). Rims that
    already met (within `RIM_MISMATCH` of their opening: the muzzle's 0.05, squashed 0.006) are left be: pinned,
    the muzzle's key shapes lost 25 %. `carried`, `target`, `points` `(51,3)`: the avatar's landmarks so far,
    the source's, the given ones (in their rows)."""
    pairs = []
    for mine, theirs, (_, (a, b), start) in zip(rims(v, f, carried, True), rims(skin.neutral, skin.faces, target),
                                                OPENINGS):
        if mine is None or theirs is None:
            continue
        off = np.linalg.norm(moved[mine] - closest_on_loop(moved[mine], skin.neutral[theirs]), axis=1).max()
        if off > RIM_MISMATCH * np.linalg.norm(target[dlib(a)] - target[dlib(b)]):
            pairs.append((mine, rim_targets(v[mine], skin.neutral[theirs], points[dlib(start)], target[dlib(start)],
                                            _up(points), _up(target)), theirs, start))
    return pairs


def part_places(points: np.ndarray, source: np.ndarray):
    """Where the other points of its part (`PARTS`: a brow, an eye, the nose, the mouth) put each of `points
    (51,3)`, and how far it lies from there in eye spans: `(51,3), (51,)`. The source's part (`source (51,3)`) is
    mapped onto those others by the affine map nearest their similarity (`affine_near`: a snout's longer nose, a
    cartoon's bigger eyes are still their part's shape), then the point left out compared with its image. A
    registration can carry one point far off while the rest land well (the goat's inner eye corners, at the back
    of its head); its own fit to the source surface does not show that, and its part's shape does."""
    span = np.linalg.norm(points[dlib(36)] - points[dlib(45)])
    place = points.copy()

    def left_out(i, trusted):
        others = trusted[trusted != i]
        fit = affine_near(source[others], points[others], stiffness=0.1)  # 0.01 lets five flat points shear
        place[i] = fit.apply(source[[i]])[0]

    for idx in PARTS.values():
        for i in idx:
            left_out(i, idx)
        out = np.linalg.norm(place[idx] - points[idx], axis=1) / span
        worst = idx[np.argmax(out)]
        if out.max() > OUT_OF_PART:  # one point far off spoils its part's map for the others: judged without it
            for i in idx[idx != worst]:
                left_out(i, idx[idx != worst])
    return place, np.linalg.norm(place - points, axis=1) / span


def opened_as_source(points: np.ndarray, source: np.ndarray, eye: int, keep: np.ndarray) -> np.ndarray:
    """`points (51,3)` with eye `eye`'s (0: the subject's right, `EYES`) four lid points moved away from its
    corners' line, each lid alike, until the eye opens as far for its width as the source's (`source (51,3)`):
    the mean lid gap over the corner-to-corner width. `keep (51,)` bool: points not to move (the given)."""
    corners, pairs = EYES[eye]

    def opening(p):
        return np.mean([np.linalg.norm(p[dlib(u)] - p[dlib(l)]) for u, l in pairs]) / \
            np.linalg.norm(p[dlib(corners[1])] - p[dlib(corners[0])])

    a, b = points[dlib(corners[0])], points[dlib(corners[1])]
    axis = (b - a) / np.linalg.norm(b - a)
    lids = [dlib(i) for pair in pairs for i in pair if not keep[dlib(i)]]
    foot = a + ((points[lids] - a) @ axis)[:, None] * axis
    out = points.copy()
    # at most 4x either way: lids registered onto one line would otherwise be thrown off the face
    out[lids] = foot + np.clip(opening(source) / max(opening(points), 1e-12), 0.25, 4.0) * (points[lids] - foot)
    return out


def closed_lips(v, f, moved, source_surface: Surface, target: np.ndarray) -> np.ndarray:
    """The inner lips `INNER_LIPS` `(6,3)` of a mouth with no opening (a statue's, a goat's), in the avatar's
    frame `v` (registered: `moved`), carried from `LIP_SHARE` of the way out from the source's inner lips
    (`target (51,3)`) toward its outer lips. The source's inner lips lie on its mouth opening's rim, where the
    lips turn inward, and on a closed mouth their closest points fall in the crease where the lips meet, the two
    lips' points on one spot (Nefertiti: dlib 62 and 66 0.01 of the mouth's width apart): a jawOpen then pulls one
    place two ways and opened her mouth 0.09 of its size against 0.21 from the hand-placed points. From a fifth
    of the way out they land on each lip's own face of the crease: 0.20 (Demosthenes 0.28 -> 0.32 against 0.33)."""
    out, face = source_surface.closest(target[INNER_LIPS] + LIP_SHARE * (target[OUTER_LIPS] - target[INNER_LIPS]))
    return _carried(v, f, moved, out, source_surface.normals[face])[0]


def _carried(vertices: np.ndarray, faces: np.ndarray, moved: np.ndarray, target: np.ndarray,
             normals: np.ndarray):
    """The avatar points `(51,3)` (its own frame, `vertices`) whose registered places (`moved`) are nearest the
    source's landmarks `target` among those facing their way (`normals (51,3)`, the source's there: closest
    *valid* points, paper §4.2.2; where a closed mouth's lips meet, the nearest point can be the other lip's),
    and those registered places."""
    surface = Surface(moved, faces)
    near, hit, valid = surface.closest_valid(target, normals)
    if not valid.all():
        near[~valid], hit[~valid] = surface.closest(target[~valid])
    return np.einsum("ij,ijk->ik", barycentric(near, moved[faces[hit]]), vertices[faces[hit]]), near


# The openings a rim can pin: each one's contour (dlib points), the two corners that give its width, and the
# given point its rim is walked from (`rim_targets`): the eyes from their outer corners, the mouth (its rim,
# where the lips meet the mouth's inside) from its right corner.
OPENINGS = ((range(36, 42), (36, 39), 36), (range(42, 48), (42, 45), 45), (range(60, 68), (60, 64), 48))
EYES = tuple((corners, EYELIDS[side]) for (_, corners, _), side in zip(OPENINGS, "RL"))  # corners, (upper, lower)s


def rims(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, given_only: bool = False) -> list:
    """Each of `OPENINGS` as its rim's vertex ids in order, or None where the mesh has no opening near its
    landmark points `points (51,3)` (`given_only`: near the given corner it is walked from; the others,
    carried, can be half an eye off where the eyes face the sides)."""
    from .landmarks_auto import boundary_loops, loop_near
    from rgbd_retarget.keyshapes.method.gradients import boundary_edges

    wv, wf, index = welded(vertices, faces)
    loops = boundary_loops(boundary_edges(wf)[0])
    first = np.unique(index, return_index=True)[1]  # a welded vertex's first original one
    out = []
    for contour, (a, b), start in OPENINGS:
        near = points[[dlib(start)]] if given_only else points[[dlib(i) for i in contour]]
        loop = loop_near(loops, wv, near, np.linalg.norm(points[dlib(a)] - points[dlib(b)]))
        out.append(None if loop is None else first[loop])
    return out


def _on_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Each of `points (k,3)`'s closest point on the segments `a (s,3)` -> `b (s,3)` `(k,3)`, which segment
    `(k,)` and where along it `(k,)` in [0, 1]."""
    ab = b - a
    t = np.clip(np.einsum("ksd,sd->ks", points[:, None] - a[None], ab) / (ab * ab).sum(1), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    j = np.argmin(np.linalg.norm(foot - points[:, None], axis=2), axis=1)
    k = np.arange(len(points))
    return foot[k, j], j, t[k, j]


def closest_on_loop(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """The closest points `(k,3)` to `points (k,3)` on the closed polyline `loop (s,3)`."""
    return _on_segments(points, loop, np.roll(loop, -1, axis=0))[0]


def lids_beside_rims(carried, v, f, skin, target, points, pairs) -> np.ndarray:
    """`carried (51,3)` with each pinned eye's four lid points standing to its rim as the source's stand to
    theirs (`beside_rim`). Not its corners: the outer one is given, and the source's inner corner lies off its
    rim (ICT's at the caruncle, 0.06 eye spans from the rim's far end) beside the rim's sharpest turn, where the
    rim's frame swings from one rim point to the next; the registration, the rims pinned, holds the surface
    around it better (the side-eyed muzzle's inner corners 0.034 / 0.040 -> 0.023 / 0.030 eye spans off, its key
    shapes' error over its own landmarks' +5.5 % -> +4.7 %; the cartoon's +3.7 % -> +4.2 %)."""
    from rgbd_retarget.keyshapes.method.gradients import vertex_normals

    out = carried.copy()
    my_normals, their_normals = vertex_normals(v, f), vertex_normals(skin.neutral, skin.faces)
    for mine, _, theirs, start in pairs:
        if start == 48:  # the inner lips placed so by the mouth's rim: the muzzle's key shapes lost 6 %
            continue
        idx = [dlib(i) for i in ((37, 38, 40, 41) if start == 36 else (43, 44, 46, 47))]
        rims_walked = []
        for loop, normals, corner, up in ((v[mine], my_normals[mine], points[dlib(start)], _up(points)),
                                          (skin.neutral[theirs], their_normals[theirs], target[dlib(start)],
                                           _up(target))):
            order, closed, share, far = _walk(loop, corner, up)
            rims_walked.append((closed, normals[np.r_[order, order[0]]], share, far))
        out[idx] = beside_rim(target[idx], rims_walked[1], rims_walked[0])
    return out


def _up(points: np.ndarray) -> np.ndarray:
    """The face's up `(3,)` from the five: mouth corners' midpoint to the eye corners'."""
    return points[list(FIVE[:2])].mean(axis=0) - points[list(FIVE[3:])].mean(axis=0)


def _walk(loop: np.ndarray, corner: np.ndarray, up: np.ndarray):
    """A closed rim `loop (r,3)` walked from its point nearest `corner`, first along the upper lid or lip (the
    half higher along `up`): the order `(r,)`, the walked points closed `(r+1,3)`, each one's share `(r+1,)` of
    the way round and the share of the point farthest from the start (the other corner)."""
    start = int(np.argmin(np.linalg.norm(loop - corner, axis=1)))
    order = np.roll(np.arange(len(loop)), -start)
    half = len(loop) // 2
    if (loop[order[1:half]] @ up).mean() < (loop[order[half + 1:]] @ up).mean():
        order = np.r_[order[0], order[1:][::-1]]
    closed = loop[np.r_[order, order[0]]]
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
    share = arc / arc[-1]
    return order, closed, share, share[np.argmax(np.linalg.norm(closed - closed[0], axis=1))]


def _reshare(share: np.ndarray, far: float, to_far: float) -> np.ndarray:
    """Shares of the way round one rim `(k,)` as shares of another's, the far ends (the other corner: the point
    farthest from where the walk starts) matched: each lid's share stretched to the other's."""
    return np.where(share <= far, share * to_far / far, to_far + (share - far) * (1 - to_far) / (1 - far))


def rim_targets(mine: np.ndarray, theirs: np.ndarray, my_corner: np.ndarray, their_corner: np.ndarray,
                my_up: np.ndarray, their_up: np.ndarray) -> np.ndarray:
    """Each point of the rim `mine (r,3)` (a closed loop, in order) matched to the point of the rim `theirs
    (s,3)` at the same share of the way along its lid, both walked from their corner (`_walk`): `(r,3)`."""
    order, _, share, far = _walk(mine, my_corner, my_up)
    _, line, their_share, their_far = _walk(theirs, their_corner, their_up)
    out = np.empty_like(mine)
    at = _reshare(share[:-1], far, their_far)
    out[order] = np.stack([np.interp(at, their_share, line[:, c]) for c in range(3)], axis=1)
    return out


def _rim_frame(closed: np.ndarray, normals: np.ndarray, share: np.ndarray, at: np.ndarray):
    """Points `(k,3)` of a walked rim at shares `at (k,)`, and there the rim's direction, the surface's normal
    and the direction across the rim in the surface, each `(k,3)`."""
    j = np.clip(np.searchsorted(share, at, side="right") - 1, 0, len(share) - 2)
    w = ((at - share[j]) / np.maximum(share[j + 1] - share[j], 1e-12))[:, None]
    point = closed[j] + w * (closed[j + 1] - closed[j])
    along = closed[j + 1] - closed[j]
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    normal = normals[j] + w * (normals[j + 1] - normals[j])
    normal -= (normal * along).sum(1, keepdims=True) * along
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return point, along, normal, np.cross(normal, along)


def beside_rim(theirs: np.ndarray, their_rim: tuple, mine: tuple) -> np.ndarray:
    """The source's contour points `theirs (k,3)` carried to stand to the avatar's rim as they stand to the
    source's: each one's nearest rim point, by share of the way round, and its offset in the rim's frame there
    (along it, off the surface, across it), scaled by the rims' lengths. A rim is (walked points `(r+1,3)`, their
    normals `(r+1,3)`, shares `(r+1,)`, the far end's share): `_walk`'s, with the surface's normals."""
    closed, normals, share, far = their_rim
    _, j, t = _on_segments(theirs, closed[:-1], closed[1:])
    at = share[j] + t * (share[j + 1] - share[j])
    p, u, n, x = _rim_frame(closed, normals, share, at)
    offset = theirs - p
    coords = [(offset * e).sum(1, keepdims=True) for e in (u, n, x)]
    length = lambda rim: np.linalg.norm(np.diff(rim, axis=0), axis=1).sum()  # noqa: E731
    scale = length(mine[0]) / length(closed)
    q, u, n, x = _rim_frame(*mine[:3], _reshare(at, far, mine[3]))
    return q + scale * (coords[0] * u + coords[1] * n + coords[2] * x)


def face_of(avatar: BlendshapeModel, given: Landmarks) -> np.ndarray:
    """`(m,)` bool: the faces of the pieces the five given points lie on (welded at UV seams): the skin, not the
    eyeballs, teeth or hair beside it."""
    _, f, _ = welded(avatar.neutral, avatar.faces)
    component = vertex_components(f, int(f.max()) + 1)[f[:, 0]]
    return np.isin(component, component[given.face[list(FIVE)]])


def _source_skin(source: BlendshapeModel) -> BlendshapeModel:
    """The source's matching surface (for ICT: face, head and neck) with its landmarks."""
    used, faces = np.unique(source.faces[source.surface_faces()], return_inverse=True)
    skin = BlendshapeModel(source.neutral[used], faces.reshape(-1, 3))  # no key shapes: only its surface is used
    positions = source.landmark_positions()
    q, face = Surface(skin.neutral, skin.faces).closest(positions)
    skin.landmarks = Landmarks(face, barycentric(q, skin.neutral[skin.faces[face]]), -np.ones(len(face), np.int64))
    return skin


def _shortest_path(graph: sp.csr_matrix, start: int, end: int):
    """The vertex ids `(k,)` of the shortest path from `start` to `end` over `graph`'s weighted edges, or None
    where none joins them."""
    from scipy.sparse.csgraph import dijkstra

    _, before = dijkstra(graph, directed=True, indices=start, return_predecessors=True)
    path = [end]
    while path[-1] != start and before[path[-1]] >= 0:
        path.append(int(before[path[-1]]))
    return np.array(path[::-1]) if path[-1] == start else None


def _at_share(line: np.ndarray, share) -> np.ndarray:
    """The points `(..., 3)` at `share` of the way along the polyline `line (k,3)` by its length."""
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    return np.stack([np.interp(arc[-1] * np.asarray(share), arc, line[:, c]) for c in range(3)], axis=-1)


def along_ridge(surface: Surface, points: np.ndarray) -> np.ndarray:
    """`points (51,3)` with the nose bridge's two middle points (dlib 28, 29) at a third and two thirds of the
    shortest path on `surface` from its top (27) to the tip (30): down a long snout's ridge, where a carried
    source nose (short) leaves them bunched at the top."""
    vertices = surface.vertices
    top, tip = (int(np.argmin(np.linalg.norm(vertices - points[dlib(i)], axis=1))) for i in (27, 30))
    path = _shortest_path(surface.graph, top, tip)
    if path is None:
        return points
    line = np.r_[points[dlib(27)][None], vertices[path[1:-1]], points[dlib(30)][None]]
    out = points.copy()
    out[[dlib(28), dlib(29)]] = _at_share(line, [1 / 3, 2 / 3])
    return out


CREASE_BEND = 1.0  # how much cheaper a step along a crease is than over a bulge (`crease`): e^(-2x) at the most
CREASE_POINTS = 41


def crease(surface: Surface, a: np.ndarray, b: np.ndarray):
    """The crease from `a (3,)` to `b (3,)` over `surface` (where closed lips meet, between the mouth's
    corners), `(CREASE_POINTS, 3)`: the shortest path whose edges cost their length times ``e^(CREASE_BEND
    (κ_i + κ_j))``, `κ` a vertex's mean curvature times the mean edge (-1 to 1), then smoothed on the surface (a
    path over vertices zigzags across the crease it follows); None where no path joins them."""
    v = surface.vertices
    bend = mean_curvature(v, surface.faces)
    if np.median(bend) < 0:  # faces wound inward: a head bulges on the whole
        bend = -bend
    kappa = np.clip(bend * surface.mean_edge, -1, 1)
    g = surface.graph.tocoo()
    graph = sp.csr_matrix((g.data * np.exp(CREASE_BEND * (kappa[g.row] + kappa[g.col])), (g.row, g.col)),
                          shape=g.shape)
    ends = [int(np.argmin(np.linalg.norm(v - p, axis=1))) for p in (a, b)]
    path = _shortest_path(graph, *ends)
    if path is None:
        return None
    line = _at_share(np.r_[a[None], v[path[1:-1]], b[None]], np.linspace(0, 1, CREASE_POINTS))
    for _ in range(10):
        line[1:-1] = surface.closest(0.5 * line[1:-1] + 0.25 * (line[:-2] + line[2:]))[0]
    return line


LOWER_LIPS, UNDER_LIPS = INNER_LIPS[3:], OUTER_LIPS[3:]  # the lower inner lips but the corner, the outer under each
WRONG_SIDE = 0.03  # mouth widths across the crease that put an inner lip on the other lip's side


def lips_by_crease(surface: Surface, points: np.ndarray, source: np.ndarray) -> np.ndarray:
    """`points (51,3)` of a closed mouth with its lower lip placed by the crease where the lips meet, where the
    registration carried the source's lower lip onto the avatar's upper one (its lower inner lips, `LOWER_LIPS`,
    over the crease on the nose's side): a goat's mouth opens under its muzzle, the lower lip facing down behind
    the upper, and the source's forward-facing lower lip lands on the upper lip (both inner lips on one lip, the
    jaw made from them opening 0.28 of the mouth against 0.93 from the hand-placed). The outer lower lips
    (`UNDER_LIPS`) go as far from the crease, away from the nose, as the source's lie from its inner lips, and
    every inner lip `LIP_SHARE` of the way from the crease to its outer lip. `source (51,3)`: the source's."""
    line = crease(surface, points[dlib(48)], points[dlib(54)])
    if line is None:
        return points
    width = np.linalg.norm(points[dlib(54)] - points[dlib(48)])

    def across(p):  # the crease's point nearest each of `p (k,3)`, and the unit way across it toward the nose
        q, j, _ = _on_segments(p, line[:-1], line[1:])
        way = np.cross(surface.normals[surface.closest(q)[1]], line[j + 1] - line[j])
        way /= np.linalg.norm(way, axis=1, keepdims=True)
        return q, way * np.sign(np.einsum("ij,ij->i", points[dlib(30)] - q, way))[:, None]

    q, way = across(points[LOWER_LIPS])
    if np.einsum("ij,ij->i", points[LOWER_LIPS] - q, way).mean() < WRONG_SIDE * width:
        return points
    out = points.copy()
    q, way = across(points[UNDER_LIPS])
    height = np.linalg.norm(source[UNDER_LIPS] - source[LOWER_LIPS], axis=1) / \
        np.linalg.norm(source[dlib(54)] - source[dlib(48)]) * width
    for k, i in enumerate(UNDER_LIPS):  # walked over the surface in five steps, away from the nose
        at, step = q[k], -way[k] * height[k] / 5
        for _ in range(5):
            ahead = surface.closest((at + step)[None])[0][0]
            step = (ahead - at) / max(np.linalg.norm(ahead - at), 1e-12) * height[k] / 5
            at = ahead
        out[i] = at
    q, _ = across(out[INNER_LIPS])
    out[INNER_LIPS] = q + LIP_SHARE * (out[OUTER_LIPS] - q)
    return out


def preview(ctx, avatar: BlendshapeModel, fitted: FittedLandmarks, size: int = 480) -> np.ndarray:
    """`(size, 2*size, 3)` uint8: the avatar's face from its front and from one side, the given
    points green, the placed ones yellow (red below 0.3 confidence); a point hidden by the surface is not drawn."""
    import cv2
    from scipy.spatial.transform import Rotation

    from rgbd_retarget.render.camera import Intrinsics, front_rotation, look_at_model
    from rgbd_retarget.render.renderer import Renderer

    points = fitted.landmarks.positions(avatar.neutral, avatar.faces)
    k = Intrinsics.from_fov(size, size, 30.0)
    renderer = Renderer(ctx, BlendshapeModel(avatar.neutral, avatar.faces), k)
    colour = np.where(fitted.given[:, None], [60, 230, 90], np.where(fitted.confidence[:, None] < 0.3,
                                                                        [235, 60, 60], [255, 200, 40]))
    front = front_rotation(BlendshapeModel(avatar.neutral, avatar.faces, landmarks=fitted.landmarks))
    centre = points.mean(axis=0)
    reach = np.linalg.norm(points - centre, axis=1).max()
    around = avatar.neutral[np.linalg.norm(avatar.neutral - centre, axis=1) < 1.6 * reach]  # the face, framed
    views = []
    for turn in (0.0, 60.0):
        rotation = Rotation.from_euler("y", turn, degrees=True).as_matrix() @ front
        r, t = look_at_model(around, k, rotation, margin=1.1)
        renderer.draw(None, r, t)
        image, depth = renderer.read_color().copy(), renderer.read_depth()
        cam = points @ r.T + t
        for (u, v), z, c in zip(k.project(cam), cam[:, 2], colour):
            x, y = int(round(u)), int(round(v))
            if 0 <= x < size and 0 <= y < size and z <= depth[y, x] * 1.01 + 1e-4:
                cv2.circle(image, (x, y), 3, tuple(int(a) for a in c), -1, cv2.LINE_AA)
        views.append(image)
    return np.concatenate(views, axis=1)
