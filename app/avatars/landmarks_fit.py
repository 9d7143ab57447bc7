"""`retarget landmarks fit`: the 51 landmarks of any face from a few the user gives (at least the outer eye
corners, the nose tip and the mouth corners), for faces no human-face detector knows (a horse, a goat, a cartoon).

The source face is carried onto the avatar through the given points: the avatar's face, aligned to the source by
them (Umeyama), is registered onto the source surface with the given points pinned (the method's step 2, paper
eqs. 10-13, the given points as its only landmark constraints), and each landmark not given goes to the avatar
point that lands nearest to the source's. Then each is put on its feature where the mesh shows one: the lids and
lids on the margins of the eyes' openings (an avatar with separate eyeballs has a hole at each eye), the nose
bridge down the snout's ridge (a shortest path on the surface from between the eyes to the tip).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import NAMES, N_LANDMARKS, Landmarks, dlib
from rgbd_retarget.keyshapes.method.align import affine_near
from rgbd_retarget.keyshapes.method.closest import Surface, barycentric
from rgbd_retarget.keyshapes.method.gradients import unique_edges, vertex_components
from rgbd_retarget.keyshapes.method.parts import welded
from rgbd_retarget.keyshapes.method.proxy import decimated
from rgbd_retarget.keyshapes.method.registration import register
from rgbd_retarget.keyshapes.model import BlendshapeModel


FIVE = tuple(dlib(i) for i in (36, 45, 30, 48, 54))  # outer eye corners, nose tip, mouth corners
RIM_MISMATCH = 0.1  # eye widths between the avatar's registered rim and the source's that call for pinning them
MAX_VERTICES = 40_000  # a bigger face is registered on a decimated stand-in (the pipeline's proxy size)


@dataclass
class FittedLandmarks:
    landmarks: Landmarks
    confidence: np.ndarray   # (51,) in [0, 1]: 1 where given
    given: np.ndarray        # (51,) bool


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
    # the registration runs on the face's piece(s), welded at UV seams, decimated where big
    v, f, _ = welded(avatar.neutral, avatar.faces[face])
    if len(np.unique(f)) > MAX_VERTICES:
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
    moved = register(aligned, f, pins, target[mask], source_surface, source_surface.mean_edge)
    carried, near = _carried(v, f, moved, target)
    # Where both faces have openings at the eyes (eyeballs of their own) and the first registration left the
    # avatar's rim off the source's (eyes bigger, smaller or turned), a second one pins each of the avatar's rims
    # onto the source's, point by point at the same share of the way round from the outer corner, so the eyes'
    # size, shape and facing come from the mesh (the big-eyed cartoon's blinks from the fitted landmarks left
    # 0.29 of the gap, 0.04 with its rims). Where the rims already met (within `RIM_MISMATCH` eye widths: the
    # muzzle 0.05, squashed 0.006), they are left be: pinned, the muzzle's key shapes lost 25 %.
    pairs = []
    eye_width = np.linalg.norm(target[dlib(36)] - target[dlib(39)])
    for mine, theirs, outer in zip(eye_rims(v, f, carried, True), eye_rims(skin.neutral, skin.faces, target),
                                   (dlib(36), dlib(45))):
        if mine is None or theirs is None:
            continue
        off = np.linalg.norm(moved[mine] - closest_on_loop(moved[mine], skin.neutral[theirs]), axis=1).max()
        if off > RIM_MISMATCH * eye_width:
            pairs.append((mine, rim_targets(v[mine], skin.neutral[theirs], points[outer], target[outer], _up(points),
                                            _up(target))))
    if pairs:  # pinned as the given points are: held only as firmly as the rest, the rims stayed 9 mm off
        ids = np.concatenate([mine for mine, _ in pairs])
        rims = sp.csr_matrix((np.ones(len(ids)), (np.arange(len(ids)), ids)), shape=(len(ids), len(v)))
        moved = register(aligned, f, sp.vstack([pins, rims]).tocsr(),
                         np.concatenate([target[mask]] + [at for _, at in pairs]), source_surface,
                         source_surface.mean_edge)
        carried, near = _carried(v, f, moved, target)
    span = np.linalg.norm(target[dlib(36)] - target[dlib(45)])
    confidence = 0.8 * np.exp(-np.linalg.norm(near - target, axis=1) / (0.1 * span))
    carried[mask] = points[mask]
    carried = along_ridge(v, f, carried)
    # every point on the user's mesh (the face's pieces), then the contours on the openings' margins
    on_face = np.flatnonzero(face)
    q, hit = Surface(avatar.neutral, avatar.faces[on_face]).closest(carried)
    hit = on_face[hit]
    marks = Landmarks(hit, barycentric(q, avatar.neutral[avatar.faces[hit]]), -np.ones(N_LANDMARKS, dtype=np.int64))
    # The lids stay where the source's carried lands, not on the rim of an eye's opening (`landmarks auto`'s
    # `lids_on_margins`): a skin's rim at the eye is the lid's back edge, against the eyeball, where the source's
    # lid points (and a hand) sit on its front edge; moved there, ICT identity 1 squashed lost 0.03 eye spans at
    # the lids and its blinks' error went 0.15 -> 0.65.
    for k in np.flatnonzero(mask):  # the given points stay exactly as given
        marks.face[k], marks.bary[k], marks.vertex[k] = given.face[k], given.bary[k], given.vertex[k]
    confidence[mask] = 1.0
    return FittedLandmarks(marks, confidence, mask.copy())


def _carried(vertices: np.ndarray, faces: np.ndarray, moved: np.ndarray, target: np.ndarray):
    """The avatar points `(51,3)` (its own frame, `vertices`) whose registered places (`moved`) are nearest the
    source's landmarks `target`, and those nearest registered places."""
    near, hit = Surface(moved, faces).closest(target)
    return np.einsum("ij,ijk->ik", barycentric(near, moved[faces[hit]]), vertices[faces[hit]]), near


def eye_rims(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, corners_only: bool = False) -> list:
    """Each eye's opening (right, left) as its rim's vertex ids in order, or None where the mesh has none near
    the eye's landmark points `points (51,3)` (`corners_only`: near its outer corner, the point a user gives;
    the others, carried, can be off by half an eye where the eyes face the sides)."""
    from .landmarks_auto import EYES, boundary_loops, loop_near
    from rgbd_retarget.keyshapes.method.gradients import boundary_edges

    wv, wf, index = welded(vertices, faces)
    loops = boundary_loops(boundary_edges(wf)[0])
    first = np.unique(index, return_index=True)[1]  # a welded vertex's first original one
    out = []
    for contour, a, b in EYES:
        e = points[[dlib(i) for i in contour]]
        outer = 3 if contour.start == 42 else 0
        loop = loop_near(loops, wv, e[[outer]] if corners_only else e, np.linalg.norm(e[a] - e[b]))
        out.append(None if loop is None else first[loop])
    return out


def closest_on_loop(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """The closest points `(k,3)` to `points (k,3)` on the closed polyline `loop (s,3)`."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ksd,sd->ks", points[:, None] - a[None], ab) / (ab * ab).sum(1), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    best = np.argmin(np.linalg.norm(foot - points[:, None], axis=2), axis=1)
    return foot[np.arange(len(points)), best]


def _up(points: np.ndarray) -> np.ndarray:
    """The face's up `(3,)` from the five: mouth corners' midpoint to the eye corners'."""
    return points[list(FIVE[:2])].mean(axis=0) - points[list(FIVE[3:])].mean(axis=0)


def rim_targets(mine: np.ndarray, theirs: np.ndarray, my_corner: np.ndarray, their_corner: np.ndarray,
                my_up: np.ndarray, their_up: np.ndarray) -> np.ndarray:
    """Each point of the rim `mine (r,3)` (a closed loop, in order) matched to the point of the rim `theirs
    (s,3)` at the same share of the way round, both starting at the point nearest their outer corner and going
    first along the upper lid (the neighbour higher along their `up`): `(r,3)`."""
    def walk(loop, corner, up):
        start = int(np.argmin(np.linalg.norm(loop - corner, axis=1)))
        order = np.roll(np.arange(len(loop)), -start)
        if loop[order[-1]] @ up > loop[order[1]] @ up:
            order = np.r_[order[0], order[1:][::-1]]
        closed = loop[np.r_[order, order[0]]]
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
        return order, closed, arc / arc[-1]

    order, _, share = walk(mine, my_corner, my_up)
    _, line, their_share = walk(theirs, their_corner, their_up)
    out = np.empty_like(mine)
    out[order] = np.stack([np.interp(share[:-1], their_share, line[:, c]) for c in range(3)], axis=1)
    return out


def face_of(avatar: BlendshapeModel, given: Landmarks) -> np.ndarray:
    """`(m,)` bool: the faces of the pieces the five given points lie on (welded at UV seams): the skin, not the
    eyeballs, teeth or hair beside it."""
    _, f, _ = welded(avatar.neutral, avatar.faces)
    component = vertex_components(f, int(f.max()) + 1)[f[:, 0]]
    return np.isin(component, component[given.face[list(FIVE)]])


def _source_skin(source: BlendshapeModel) -> BlendshapeModel:
    """The source's matching surface (for ICT: face, head and neck) with its landmarks."""
    skin, _ = source.restricted(source.surface_faces())
    positions = source.landmark_positions()
    q, face = Surface(skin.neutral, skin.faces).closest(positions)
    skin.landmarks = Landmarks(face, barycentric(q, skin.neutral[skin.faces[face]]), -np.ones(len(face), np.int64))
    return skin


def along_ridge(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """`points (51,3)` with the nose bridge's two middle points (dlib 28, 29) at a third and two thirds of the
    shortest path on the surface from its top (27) to the tip (30): down a long snout's ridge, where a carried
    source nose (short) leaves them bunched at the top."""
    from scipy.sparse.csgraph import dijkstra

    e = unique_edges(faces)
    n = len(vertices)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    top, tip = (int(np.argmin(np.linalg.norm(vertices - points[dlib(i)], axis=1))) for i in (27, 30))
    _, before = dijkstra(graph, directed=False, indices=top, return_predecessors=True)
    path = [tip]
    while path[-1] != top and before[path[-1]] >= 0:
        path.append(int(before[path[-1]]))
    if path[-1] != top:
        return points
    line = np.r_[points[dlib(27)][None], vertices[path[::-1][1:-1]], points[dlib(30)][None]]
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))]
    out = points.copy()
    for k, i in enumerate((28, 29)):
        out[dlib(i)] = [np.interp(arc[-1] * (k + 1) / 3, arc, line[:, c]) for c in range(3)]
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
