"""Automatic avatar landmarks for human-like faces (paper §4.2.2 asks the user for 51 points; this finds them).

Search orientations for the view in which the avatar's face looks at the camera (the detector's score decides),
render that view, detect the 68 points, and cast each of the 51 back onto the mesh (open3d ray casting) as a
(face, barycentric) point with a confidence. Avatars with no face the detector knows (animals, cartoons) get one
line that points to the picker.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import NAMES, Landmarks, dlib
from rgbd_retarget.keyshapes.method.closest import barycentric
from rgbd_retarget.keyshapes.method.gradients import boundary_edges
from rgbd_retarget.keyshapes.method.parts import face_parts, welded, welded_model
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.render.camera import Intrinsics, look_at_model
from rgbd_retarget.render.renderer import Renderer


@dataclass
class AutoLandmarks:
    landmarks: Landmarks
    confidence: np.ndarray   # (51,) in [0, 1]
    score: float             # the detector's score of the chosen view
    rotation: np.ndarray     # model rotation of the chosen view (face toward +z, up +y)
    image: np.ndarray        # the chosen view with the 68 points drawn
    warnings: list           # one line per contour point that sits off its contour (contour_warnings)


def candidate_rotations(step_deg: float = 45.0) -> np.ndarray:
    """Rotations that bring each of a sphere of directions to face +z, each with four rolls."""
    dirs = []
    for pitch in np.arange(-90, 91, step_deg):
        n = 1 if abs(pitch) == 90 else int(round(360 / step_deg))
        for yaw in np.arange(0, 360, 360 / n):
            dirs.append((pitch, yaw))
    out = []
    for pitch, yaw in dirs:
        base = Rotation.from_euler("yx", [-yaw, pitch], degrees=True)
        for roll in (0, 90, 180, 270):
            out.append((Rotation.from_euler("z", roll, degrees=True) * base).as_matrix())
    return np.array(out)


# Closed contours (dlib numbering, in order) and the pair of corners that gives each its size.
CONTOURS = [(range(36, 42), (36, 39)), (range(42, 48), (42, 45)), (range(48, 60), (48, 54)), (range(60, 68), (60, 64))]
# The openings a ray can pass through (the eyes and the inner lips): their corners and the contour between them.
OPENINGS = [(np.array([dlib(a), dlib(b)]), np.array([dlib(i) for i in loop if i not in (a, b)]))
            for loop, (a, b) in CONTOURS if loop.start != 48]  # the outer lip line is skin: nothing behind it
SLIT_DEPTH = 0.25  # an opening's widths behind its corners: deeper than any lid or lip curves back
MIN_SCORE = 0.5  # HOG scores of statues and clay heads run 1-2; animal heads give false faces under 0.5


def find_landmarks(ctx, avatar: BlendshapeModel, detector=None, size: int = 640, focus=None) -> AutoLandmarks:
    """The avatar's 51 landmarks, found in the view the detector likes best. `focus`: (centre `(3,)`, radius),
    where the face is (a VRM's head, `keyshapes.files.vrm.head_focus`): only what lies within it is drawn."""
    from rgbd_retarget.tracking.detector import Dlib68

    detector = detector or Dlib68(min_score=MIN_SCORE)
    centred = BlendshapeModel(avatar.neutral - avatar.neutral.mean(axis=0), avatar.faces)
    shown = centred
    if focus is not None:
        near = np.linalg.norm(avatar.neutral - focus[0], axis=1) < focus[1]
        if near[avatar.faces].all(axis=1).sum() >= 100:
            shown = BlendshapeModel(centred.neutral, centred.faces[near[avatar.faces].all(axis=1)])
    small = Intrinsics.from_fov(256, 256, 30.0)
    renderer = Renderer(ctx, shown, small, background=(0.35, 0.36, 0.38))

    def score(rot, k, r):
        r.draw(None, *look_at_model(shown.neutral[np.unique(shown.faces)], k, rot, margin=1.1))
        found = detector.find(cv2.cvtColor(r.read_color(), cv2.COLOR_RGB2GRAY))
        return -np.inf if found is None else found[1]

    best_rot, best = None, -np.inf
    for rot in candidate_rotations():
        s = score(rot, small, renderer)
        if s > best:
            best_rot, best = rot, s
    if best_rot is None:
        raise InputError("no human-like face found in any view of the avatar; click five points and place the rest "
                         "on the page 'retarget landmarks pick AVATAR' opens (or 'retarget landmarks fit')")
    for step in (20.0, 8.0):  # refine around the best view
        for axis in "xyz":
            for sign in (-1, 1):
                rot = Rotation.from_euler(axis, sign * step, degrees=True).as_matrix() @ best_rot
                s = score(rot, small, renderer)
                if s > best:
                    best_rot, best = rot, s
    k = Intrinsics.from_fov(size, size, 30.0)
    big = Renderer(ctx, shown, k, background=(0.35, 0.36, 0.38))
    r, t = look_at_model(shown.neutral[np.unique(shown.faces)], k, best_rot, margin=1.1)
    big.draw(None, r, t)
    image = big.read_color().copy()
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    found = detector.find(gray)
    if found is None:
        raise InputError("the face was found in a small view but not in the full one; place the landmarks with "
                         "'retarget landmarks pick AVATAR'")
    points = separate(detector.landmarks(gray, found[0])[17:])
    weld = welded(avatar.neutral, avatar.faces)[2]  # openings' rims are where the welded mesh has them
    marks, confidence = cast_to_mesh(centred, points, k, r, t, found[1], weld=weld)
    face, skin = face_surface(avatar, marks)
    if not face.all():  # the eyes, teeth and hair were drawn for the detector; the landmarks go on the face
        marks, confidence = cast_to_mesh(centred, points, k, r, t, found[1], face, weld)
    marks = lids_on_margins(avatar.neutral, avatar.faces, skin, marks, weld)
    for p in detector.landmarks(gray, found[0]):
        cv2.circle(image, (int(p[0]), int(p[1])), 2, (60, 230, 90), -1, cv2.LINE_AA)
    warnings = contour_warnings(marks.positions(centred.neutral, centred.faces))
    return AutoLandmarks(marks, confidence, float(found[1]), best_rot, image, warnings)


def separate(points: np.ndarray, min_px: float = 1.0) -> np.ndarray:
    """On a closed mouth the detector puts upper and lower inner-lip points on the same pixel; a landmark needs
    its own point, so coincident upper/lower pairs are moved apart vertically (upper up, lower down)."""

    out = points.copy()
    for upper, lower in ((61, 67), (62, 66), (63, 65)):
        a, b = dlib(upper), dlib(lower)
        gap = out[b, 1] - out[a, 1]
        if gap < min_px:
            mid = 0.5 * (out[a, 1] + out[b, 1])
            out[a, 1], out[b, 1] = mid - 0.5 * min_px, mid + 0.5 * min_px
    return out


OFF_CURVE = 0.3  # a contour point farther than this many contour widths from its neighbours' midpoint is suspect


def _on_margin(cam: np.ndarray, faces: np.ndarray, kept: np.ndarray, weld: np.ndarray, dirs: np.ndarray,
               depth: np.ndarray, near: np.ndarray, near_face: np.ndarray,
               samples: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Points `(k,3)` and faces `(k,)` on the margin of an opening (the surface's boundary edges, camera space
    `cam`) nearest to the rays `dirs (k,3)`, among margin points no farther from where each ray crosses its
    opening's `depth` than twice the surface point `near` is; where no margin is that close, `near`, `near_face`.
    `weld` `(n,)`: each vertex's welded one (`welded`), so a UV seam is no margin. A lid seen through its slit
    is the slit's edge, not the nearest lid surface, which can be the lid's front."""
    f = weld[faces[kept]]
    border, owner = boundary_edges(f)
    if not len(border):
        return near, near_face
    t = (np.arange(samples) + 0.5) / samples
    position = np.zeros_like(cam)
    position[f.ravel()] = cam[faces[kept].ravel()]
    a, b = position[border[:, 0]], position[border[:, 1]]
    pts = (a[:, None] * (1 - t)[None, :, None] + b[:, None] * t[None, :, None]).reshape(-1, 3)
    own = np.repeat(kept[owner], samples)
    out_p, out_f = near.copy(), near_face.copy()
    for i, (d, z) in enumerate(zip(dirs, depth)):
        u = d / np.linalg.norm(d)
        crossing = d * z
        reach = 2 * np.linalg.norm(near[i] - crossing) + 1e-12
        close = np.linalg.norm(pts - crossing, axis=1) < reach
        if not close.any():
            continue
        off = pts[close] - np.outer(pts[close] @ u, u)  # distance of each margin point from the ray
        j = np.flatnonzero(close)[np.argmin(np.linalg.norm(off, axis=1))]
        out_p[i], out_f[i] = pts[j], own[j]
    return out_p, out_f


def contour_warnings(points: np.ndarray) -> list:
    """One line for each eye or lip contour point of the 51 `(51,3)` that sits far from the curve through its two
    neighbours (its distance from their midpoint, in widths of its contour): a point cast through a slit onto
    what lies behind it, or a detector's slip. Corners are left out: they stand out of their neighbours' line
    on every face."""
    out = []
    for loop, (a, b) in CONTOURS:
        idx = [dlib(i) for i in loop]
        width = np.linalg.norm(points[dlib(a)] - points[dlib(b)])
        for j, i in enumerate(idx):
            if i in (dlib(a), dlib(b)):
                continue
            mid = 0.5 * (points[idx[j - 1]] + points[idx[(j + 1) % len(idx)]])
            off = np.linalg.norm(points[i] - mid) / width
            if off > OFF_CURVE:
                out.append(f"landmark {NAMES[i]} sits {off:.2f} contour widths off its neighbours' curve; "
                           "check it with 'retarget landmarks pick AVATAR --from FILE'")
    return out


def face_surface(avatar: BlendshapeModel, marks: Landmarks) -> tuple[np.ndarray, np.ndarray]:
    """The faces `(m,)` bool that landmarks may lie on: the skin that carries most of `marks` and the pieces
    that ride on it and are smaller than the head (brows, lashes, an eyeline, a moustache), not an eyeball, an
    iris, a tooth, a tongue, the hair or a hat (`keyshapes.method.parts.face_parts`, the pieces welded at seams); and
    the skin's faces alone `(m,)` bool."""
    vertices, faces, _, part = welded_model(avatar)
    found = face_parts(vertices, faces, marks, avatar.part_names, part, refuse=False)
    head = np.linalg.norm(np.ptp(vertices[found.skin], axis=0))
    ok = found.skin.copy()
    for c in np.unique(found.piece[found.kind == "follow"]):
        idx = found.piece == c
        ok[idx] = np.linalg.norm(np.ptp(vertices[idx], axis=0)) < 0.5 * head
    return ok[faces].all(axis=1), found.skin[faces].all(axis=1)


# Contours that lie on an opening's margin: their dlib points in order around the loop, and the slots of the
# two corners (between them in dlib order, the upper lid; after, the lower).
EYES = ((range(36, 42), 0, 3), (range(42, 48), 0, 3))


def lids_on_margins(vertices: np.ndarray, faces: np.ndarray, skin: np.ndarray, marks: Landmarks,
                    weld: np.ndarray) -> Landmarks:
    """`marks` with each eye's six points on the margin of its opening where the skin (faces `skin`, bool
    `(m,)`; `weld` `(n,)`: each vertex's welded one) has one (an avatar with separate eyeballs has a hole at
    each eye): the corners at the opening's points nearest them, each lid point on its own lid's arc at its
    place between the corners. A detector places a lid by shading, which an untextured low-poly lid gives little
    of (the game character's lower lids came out mid-eye); the margin is where the lid is. Eyes with no opening
    near them keep their points."""
    from rgbd_retarget.keyshapes.method.parts import face_frame

    v = vertices[np.unique(weld, return_index=True)[1]]
    f_skin = weld[faces[skin]]
    border, by = boundary_edges(f_skin)
    loops = boundary_loops(border)
    if not loops:
        return marks
    points = marks.positions(vertices, faces)
    up = face_frame(points)[1]
    out = Landmarks(marks.face.copy(), marks.bary.copy(), marks.vertex.copy())
    owner = {(int(i), int(j)): int(k) for (i, j), k in zip(border, np.flatnonzero(skin)[by])}
    for contour, ca, cb in EYES:
        idx = np.array([dlib(i) for i in contour])
        e = points[idx]
        loop = loop_near(loops, v, e, np.linalg.norm(e[ca] - e[cb]))
        if loop is None:
            continue
        ring = v[loop]
        a, b = (int(np.argmin(np.linalg.norm(ring - e[j], axis=1))) for j in (ca, cb))
        if a == b:
            continue
        arcs = [np.r_[np.arange(a, b + 1 if b > a else len(loop)), np.arange(0, b + 1) if b < a else []],
                np.r_[np.arange(b, a + 1 if a > b else len(loop)), np.arange(0, a + 1) if a < b else []][::-1]]
        arcs = [arc.astype(int) for arc in arcs]
        upper, lower = sorted(arcs, key=lambda arc: -(ring[arc] @ up).mean())
        axis = ring[b] - ring[a]
        slots = [(j, upper) for j in range(ca + 1, cb)] + [(j, lower) for j in range(cb + 1, len(idx))]
        for j, arc in slots + [(ca, None), (cb, None)]:
            if arc is None:
                at = ring[a if j == ca else b]
                edge = (loop[a if j == ca else b], loop[(a if j == ca else b) + 1 - len(loop)])
            else:
                at, edge = _at_fraction(ring[arc], loop[arc], (e[j] - ring[a]) @ axis / (axis @ axis), ring[a], axis)
            face = owner[tuple(sorted(edge))]
            out.face[idx[j]] = face
            out.bary[idx[j]] = barycentric(at[None], vertices[faces[face]][None])[0]
            out.vertex[idx[j]] = -1
    return out


def loop_near(loops: list, vertices: np.ndarray, contour: np.ndarray, width: float):
    """The boundary loop (`boundary_loops`) that is an eye's opening: the one nearest to the eye's contour points
    `(k,3)`, if they lie within a quarter of the eye's `width` of it and it is no more than two widths across;
    else None."""
    if not loops:
        return None
    loop = min(loops, key=lambda lp: _to_polyline(contour, vertices[lp]).mean())
    if _to_polyline(contour, vertices[loop]).mean() > 0.25 * width or \
            np.linalg.norm(np.ptp(vertices[loop], axis=0)) > 2 * width:
        return None
    return loop


def _to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distances `(k,)` of points `p` to a closed polyline's vertices (enough for choosing a loop)."""
    return np.min(np.linalg.norm(p[:, None] - line[None], axis=2), axis=1)


def _at_fraction(arc: np.ndarray, ids: np.ndarray, s: float, origin: np.ndarray, axis: np.ndarray):
    """The point on the polyline `arc (k,3)` whose projection on `axis` from `origin` is the fraction `s`
    (clipped inside the arc), and the arc's edge `(i, j)` (vertex ids `ids`) it lies on."""
    t = (arc - origin) @ axis / (axis @ axis)
    s = float(np.clip(s, min(t[0], t[-1]) + 0.02, max(t[0], t[-1]) - 0.02))
    for i in range(len(arc) - 1):
        lo, hi = sorted((t[i], t[i + 1]))
        if lo <= s <= hi and hi > lo:
            w = (s - t[i]) / (t[i + 1] - t[i])
            return arc[i] + w * (arc[i + 1] - arc[i]), (ids[i], ids[i + 1])
    i = int(np.argmin(np.abs(t - s)))
    j = min(i + 1, len(arc) - 1) if i < len(arc) - 1 else i - 1
    return arc[i], (ids[i], ids[j])


def boundary_loops(border: np.ndarray) -> list:
    """The closed loops of a mesh's boundary edges `(b,2)` (`boundary_edges`), each as its vertex ids in order;
    loops that branch (non-manifold rims) are left out."""
    nxt = {}
    for a, b in border:
        nxt.setdefault(int(a), []).append(int(b))
        nxt.setdefault(int(b), []).append(int(a))
    if any(len(n) != 2 for n in nxt.values()):
        nxt = {k: n for k, n in nxt.items() if len(n) == 2}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, prev, cur = [start], None, start
        seen.add(start)
        while True:
            options = [n for n in nxt.get(cur, []) if n != prev]
            if not options or options[0] not in nxt:
                loop = None
                break
            prev, cur = cur, options[0]
            if cur == start:
                break
            if cur in seen:
                loop = None
                break
            seen.add(cur)
            loop.append(cur)
        if loop and len(loop) >= 4:
            loops.append(np.array(loop))
    return loops


def cast_to_mesh(model: BlendshapeModel, points: np.ndarray, k: Intrinsics, r: np.ndarray, t: np.ndarray,
                 score: float, on: np.ndarray | None = None, weld: np.ndarray | None = None) \
        -> tuple[Landmarks, np.ndarray]:
    """Rays through the pixels `points (51,2)` onto the mesh posed at (r, t), or onto its faces `on` (bool
    `(m,)`) alone: surface landmarks and confidences. `weld`: each vertex's welded one (`welded`; made here if
    not given).

    Confidence falls with the detector's doubt (its score), with grazing surfaces (a point near the silhouette
    moves far on the mesh for a pixel of error) and to 0 for rays that miss.
    """
    import open3d as o3d

    cam = model.neutral @ r.T + t
    kept = np.arange(len(model.faces)) if on is None else np.flatnonzero(on)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(cam.astype(np.float32)),
                        o3d.core.Tensor(model.faces[kept].astype(np.uint32)))
    dirs = k.unproject(points[:, 0], points[:, 1], np.ones(len(points)))
    rays = np.c_[np.zeros((len(points), 3)), dirs].astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = hit["t_hit"].numpy()
    face = kept[np.minimum(hit["primitive_ids"].numpy().astype(np.int64), len(kept) - 1)]  # a miss: no id
    normals = hit["primitive_normals"].numpy()
    view = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    facing = -(normals * view).sum(axis=1)
    front = np.isfinite(t_hit) & (facing > 0)
    if front.sum() < 10:
        raise InputError("the detected landmarks do not fall on the avatar; place them with 'retarget landmarks pick'")
    # A ray through an opening (an open mouth, an eye hole) misses or meets the inside of the head: take the
    # surface point nearest to where the ray passes at the depth of its opening's landmarks (its nearest hit:
    # the lids or lips themselves; the nose and mouth stand centimetres in front of an eye), or of the other
    # landmarks for a ray in no opening. A lid or inner-lip point whose ray goes through the slit and on to the
    # socket or the mouth behind it is one too: its hit lies deeper than its opening, and its point belongs on
    # the margin of the slit, the surface nearest to where the ray crosses the opening's depth.
    depth = np.where(front, t_hit, np.median(t_hit[front]))
    gap, margin = ~front, np.zeros(len(points), dtype=bool)
    for corners, rim in OPENINGS:
        group = np.r_[corners, rim]
        if not front[group].any():
            continue
        ref = t_hit[corners][front[corners]].mean() if front[corners].any() else t_hit[group][front[group]].min()
        width = np.linalg.norm(dirs[corners[0]] - dirs[corners[1]]) * ref
        through = front[rim] & (t_hit[rim] > ref + SLIT_DEPTH * width)
        depth[rim[through]] = ref
        gap[rim[through]] = True
        depth[group[~front[group]]] = ref
        slit = np.r_[rim[through], group[~front[group]]]
        if len(slit):
            margin[slit] = True
    p = dirs * depth[:, None]
    if gap.any():
        near = scene.compute_closest_points(o3d.core.Tensor(p[gap].astype(np.float32)))
        p[gap] = near["points"].numpy()
        face[gap] = kept[near["primitive_ids"].numpy().astype(np.int64)]
    if margin.any():
        weld = welded(model.neutral, model.faces)[2] if weld is None else weld
        p[margin], face[margin] = _on_margin(cam, model.faces, kept, weld, dirs[margin], depth[margin], p[margin],
                                             face[margin])
    bary = barycentric(p, cam[model.faces[face]])
    confidence = np.clip(facing, 0, 1) * (1 / (1 + np.exp(-2 * score)))
    confidence[gap] = 0.1
    return Landmarks(face, bary, -np.ones(len(points), dtype=np.int64)), confidence
