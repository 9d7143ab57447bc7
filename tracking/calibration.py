"""Calibration to the user's face: the template's neutral bent onto the user's, and key shapes rebuilt for it.

The template's neutral is not the user's face, and left alone the difference comes out as fake expression. From
frames of a neutral face (the first second of a session), tracked with the template, each depth pixel on the
face is carried into the model's frame by that frame's fitted pose. The user's neutral is then the template's
plus a smooth displacement field D `(n,3)` over the skin: depth fixes its component along each vertex normal
(the mean signed distance of the points nearest to the vertex), and a bending prior (squared Laplacian) carries
it into what the camera did not see, decaying to no displacement far from it. Inner parts (eyes, teeth,
sockets) follow their nearest skin vertex. The user's key shapes come from the key-shape generator: deformation
transfer of the template's expressions onto the user's neutral.

The face is taken as neutral: the expression fitted to those frames with the template is mostly the template's
mismatch with this face, and taking it off the points would take off the very difference sought. Nor do the
landmarks bend the neutral: dlib's are a few millimetres from the model's landmark vertices (the brows, the
lids), and bending the face onto them made it worse. (Both measured on a synthetic performer, ICT identity 0,
detector in the loop: vertex RMS 3.1 -> 2.8 mm, weight MAE 0.027 -> 0.023.) That offset is the detector's, not
the face's: each landmark's, across the image plane, is measured over the same frames and carried by the fitter
from then on; left in, the fitter would explain it with expression. So is the pupil finder's: where it puts
each pupil while the eyes look ahead (`pupil_offsets`, with depth and from colour alone), which the fitter would
otherwise read as a look held all session (the disc finder's pupils sat 0.4-2 mm low on the synthetic performer).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from rgbd_retarget.keyshapes.landmarks import PARTS
from rgbd_retarget.keyshapes.method.gradients import vertex_normals
from rgbd_retarget.keyshapes.method.solver import Factorised
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.keyshapes.source.eyes import Eyes
from rgbd_retarget.tracking.capture.frames import RGBDFrame

from .fitter import against_corners
from .pupils import SEEN_WHOLE

# The adult interpupillary distance's mean, 63 mm (Dodgson 2004, "Variation and extrema of human interpupillary
# distance", Proc. SPIE 5291: most adults 50-75 mm, almost all 45-80). ICT's template has 63.3 mm: it is the
# prior a colour-only session's head distance rests on, where the user gives none (`scaled_to_ipd`).
IPD_RANGE_M = (0.040, 0.080)


@dataclass(frozen=True)
class CalibrationOptions:
    seconds: float = 1.0             # neutral frames collected from the start of the session
    near_m: float = 0.006            # a depth point farther than this from the face is not the face
    bending: float = 3000.0          # prior strength against curvature of the displacement (per vertex)
    decay: float = 0.01              # pull toward no displacement where nothing was seen
    max_points_per_frame: int = 6000
    rounds: int = 2                  # nearest-vertex assignments re-made on the updated neutral


def uniform_laplacian(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """`(n,n)` graph Laplacian I − D⁻¹A of the mesh edges: (L s)_i = s_i − mean of its neighbours."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(np.float64)
    degree = np.asarray(a.sum(axis=1)).ravel()
    return (sp.eye(n) - sp.diags(1.0 / np.maximum(degree, 1)) @ a).tocsr()


class NeutralObservations:
    """Depth points and detected landmarks of neutral frames, in the template's model frame."""

    def __init__(self, model: BlendshapeModel, region: np.ndarray, options: CalibrationOptions = CalibrationOptions()):
        self.options = options
        self._seen: list[np.ndarray] = []  # each frame's depth points in the model's frame (p,3)
        self.views: list[tuple] = []  # (image landmarks (51,2), R, t, intrinsics) of each frame
        self._region_neutral = model.neutral[np.asarray(region)]

    @property
    def frames(self) -> int:
        """The frames that gave depth points on the face."""
        return len(self._seen)

    def add(self, frame: RGBDFrame, rotation: np.ndarray, translation: np.ndarray,
            image_landmarks: np.ndarray | None = None, seed: int = 0, pupils=None) -> None:
        """One tracked frame: its depth on the face, carried by the fitted pose `x_cam = R x + t`, and the
        detected landmarks `(51,2)` (pixels, NaN where missing), and what the pupil finder saw (`Detection`'s
        eyes: pupils `(2,2)`, how much each shows `(2,)`, ...; None where it did not look). Cheap (it runs once
        a frame on the tracking thread): the matching to vertices waits for `points()`, in the calibration."""
        rotation = np.asarray(rotation)
        if image_landmarks is not None:
            self.views.append((np.asarray(image_landmarks, dtype=np.float64), rotation, np.asarray(translation),
                               frame.intrinsics, pupils))
        # the face's image: its neutral projected, with a margin
        k = frame.intrinsics
        u, v = k.project(self._region_neutral @ rotation.T + translation).T
        h, w = frame.depth.shape
        u0, u1 = int(max(np.floor(u.min()) - 8, 0)), int(min(np.ceil(u.max()) + 9, w))
        v0, v1 = int(max(np.floor(v.min()) - 8, 0)), int(min(np.ceil(v.max()) + 9, h))
        if u1 <= u0 or v1 <= v0:
            return
        vv, uu = np.nonzero(frame.depth[v0:v1, u0:u1] > 0)  # NaN is not > 0: a hole
        if not len(uu):
            return
        rng = np.random.default_rng(seed + self.frames)
        pick = rng.choice(len(uu), size=min(len(uu), self.options.max_points_per_frame), replace=False)
        uu, vv = uu[pick] + u0, vv[pick] + v0
        p = k.unproject(uu, vv, frame.depth[vv, uu].astype(np.float64))
        self._seen.append((p - translation) @ rotation)  # Rᵀ(p − t), row-wise

    def points(self) -> np.ndarray:
        """The frames' depth points on the face `(p,3)`, model frame: those within `2 near_m` of the
        template's face (the rest is hair, hands, background)."""
        if not self._seen:
            return np.zeros((0, 3))
        points = np.concatenate(self._seen)
        dist, _ = cKDTree(self._region_neutral).query(points)
        return points[dist < 2 * self.options.near_m]


def fit_neutral(model: BlendshapeModel, observations: NeutralObservations) -> np.ndarray:
    """The user's neutral `(n,3)` in the template's frame (metres): the template plus a smooth displacement D.

    Per round, each depth point meets its nearest skin vertex, whose normal n_i and mean signed distance d_i
    over c_i points it adds to; then D minimises, over the skin (one sparse solve of 3·skin unknowns),

        Σ_i c_i (n_iᵀ D_i − d_i)²  +  b‖L D‖²  +  ε‖D‖²
    """
    o = observations.options
    skin = np.flatnonzero(model.surface)
    neutral = model.neutral.copy()
    points = observations.points()
    if not len(points):
        return neutral
    s = len(skin)
    local = np.full(model.n_vertices, -1)
    local[skin] = np.arange(s)
    lap = uniform_laplacian(local[model.faces[model.surface_faces()]], s)
    per_frame = max(observations.frames, 1)
    prior = sp.kron(o.bending * per_frame * (lap.T @ lap) + o.decay * per_frame * sp.eye(s), sp.eye(3))
    rows = np.repeat(np.arange(3 * s).reshape(s, 3), 3, axis=1).ravel()  # of each vertex's 3x3 block
    cols = np.tile(np.arange(3 * s).reshape(s, 3), (1, 3)).ravel()
    d = np.zeros((s, 3))
    for _ in range(o.rounds):
        current = model.neutral.copy()
        current[skin] += d
        normals = vertex_normals(current, model.faces)[skin]
        dist, nearest = cKDTree(current[skin]).query(points)
        signed = ((points - current[skin][nearest]) * normals[nearest]).sum(axis=1)
        ok = (dist < o.near_m) & (np.abs(signed) < o.near_m)
        count = np.bincount(nearest[ok], minlength=s).astype(np.float64)
        mean = np.bincount(nearest[ok], weights=signed[ok], minlength=s) / np.maximum(count, 1)
        target = (normals * d).sum(axis=1) + mean  # the distance is measured from the current neutral
        blocks = count[:, None, None] * normals[:, :, None] * normals[:, None, :]  # c_i n_i n_iᵀ
        plane = sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(3 * s, 3 * s))
        rhs = ((count * target)[:, None] * normals).ravel()
        d = Factorised((plane + prior).tocsc()).solve(rhs).reshape(s, 3)
    neutral[skin] += d
    inner = np.setdiff1d(np.arange(model.n_vertices), skin)
    if len(inner):
        _, near = cKDTree(model.neutral[skin]).query(model.neutral[inner])
        neutral[inner] += d[near]
    return neutral


def facing_angles(model: BlendshapeModel, observations: NeutralObservations) -> np.ndarray:
    """How far the face turns from the camera in each neutral view `(views,)`, degrees: the angle between the
    face's forward axis and the way from its landmarks' centre to the camera."""
    centre = model.landmark_positions().mean(axis=0)
    angles = []
    for _, r, t, _, _ in observations.views:
        toward = -(r @ centre + t)
        angles.append(np.degrees(np.arccos(np.clip(r[:, 2] @ toward / np.linalg.norm(toward), -1, 1))))
    return np.array(angles)


def landmark_offsets(model: BlendshapeModel, observations: NeutralObservations, facing_deg: float = 20.0,
                     most_m: float = 0.005) -> np.ndarray:
    """Where the detector's landmarks sit on this face relative to `model`'s, `(51,3)` metres in the model's
    frame: per frame, the detected point is taken to the depth of the model's neutral landmark X = R ℓ + t
    along its ray, P = z_X K⁻¹(u, v, 1), and the offset is Rᵀ(P − X), across the image plane (depth at the
    landmarks is left to the neutral fit); the median over the frames, zero for a landmark never seen.

    Only frames whose face turns at most `facing_deg` from the camera count (if any do), and an offset over
    `most_m` is taken for a detection gone wrong, not the detector's habit, and left out: on a performance that
    turns its head 30° in the neutral second, in side light, an eye's points came out 8-11 mm off, and the
    fitter read them as a blink held for the rest of the session (r(eyeBlink) 0.16)."""
    marks = model.landmark_positions()
    offsets = []
    for uv, r, t, k, _ in observations.views:
        x = marks @ r.T + t
        offsets.append((k.unproject(uv[:, 0], uv[:, 1], x[:, 2]) - x) @ r)  # Rᵀ(P − X), row-wise
    if not offsets:
        return np.zeros_like(marks)
    offsets, facing = np.array(offsets), facing_angles(model, observations)
    if (facing <= facing_deg).any():
        offsets = offsets[facing <= facing_deg]
    median = np.nan_to_num(np.nanmedian(offsets, axis=0))
    return np.where((np.linalg.norm(median, axis=1) <= most_m)[:, None], median, 0.0)


def mouth_offsets(model: BlendshapeModel, observations: NeutralObservations) -> np.ndarray:
    """`landmark_offsets` of the mouth's 20 points alone, `(51,3)` (the rest zero): colour only's calibration.

    From colour alone the neutral second's poses are 3-4° off, and offsets learnt at every landmark learn that
    error too (four webcam-like performances, ad hoc: rotation error 3.7° -> 4.5°, gaze 4.3° -> 6.3°). The
    mouth's habit is the detector's largest and what the weights misread most (a closed mouth read as jawOpen
    0.1, the smiles at a third of the truth); learnt there alone: MAE 0.041 -> 0.039, r(mouthSmile) 0.76 / 0.93
    -> 0.81 / 0.98, rotation 3.7° -> 3.5°, blinks and gaze as they were."""
    offsets = np.zeros((51, 3))
    offsets[PARTS["mouth"]] = landmark_offsets(model, observations)[PARTS["mouth"]]
    return offsets


def pupil_offsets(model: BlendshapeModel, observations: NeutralObservations, corners: float,
                  facing_deg: float = 20.0) -> np.ndarray | None:
    """Where the pupil finder puts each eye's pupil looking ahead, relative to the model's, `(2,3)` metres in the
    model's frame (the fitter reads a pupil less `corners` of its eye corners' offset, so that is taken off here
    as there); per eye the median over the neutral frames that face the camera and show its pupil whole (zero
    where none do). None without eyeballs, or where no frame faced the camera (a head turned far misplaces a
    pupil by millimetres: the offsets would read as a look held all session)."""
    eyes = Eyes.of(model)
    if eyes is None:
        return None
    marks = model.landmark_positions()
    offsets = []
    for (uv, r, t, k, pupils), facing in zip(observations.views, facing_angles(model, observations)):
        if pupils is None or facing > facing_deg:
            continue
        x = eyes.pupils @ r.T + t
        seen = against_corners(pupils[0], uv, k.project(marks @ r.T + t), corners)
        off = (k.unproject(seen[:, 0], seen[:, 1], x[:, 2]) - x) @ r
        offsets.append(np.where((np.asarray(pupils[1]) >= SEEN_WHOLE)[:, None], off, np.nan))
    if not offsets:
        return None
    offsets = np.array(offsets)
    whole = ~np.isnan(offsets[..., 0])
    return np.array([np.median(offsets[whole[:, e], e], axis=0) if whole[:, e].any() else np.zeros(3)
                     for e in range(2)])


def calibrated_model(template: BlendshapeModel, neutral: np.ndarray) -> BlendshapeModel:
    """The user's rig: `neutral` with the template's key shapes carried onto it by the key-shape generator."""
    from rgbd_retarget.keyshapes.method.pipeline import Options, generate

    user = replace(template, neutral=neutral, deltas=np.zeros((0, template.n_vertices, 3)), names=[])
    rig, _ = generate(user, template, Options())
    return rig


def pupil_distance(model: BlendshapeModel) -> float:
    """The distance between the model's pupils looking ahead, metres (its eyes' contours' centres where it has
    no eyeballs)."""
    eyes = Eyes.of(model)
    if eyes is not None:
        return float(np.linalg.norm(eyes.pupils[0] - eyes.pupils[1]))
    p = model.landmark_positions()
    return float(np.linalg.norm(p[PARTS["eye_left"]].mean(axis=0) - p[PARTS["eye_right"]].mean(axis=0)))


def checked_ipd(ipd_m: float) -> float:
    """`ipd_m` if it is a person's interpupillary distance (metres), else the one line that says what to give."""
    from rgbd_retarget.keyshapes.errors import InputError

    if not IPD_RANGE_M[0] <= ipd_m <= IPD_RANGE_M[1]:
        raise InputError(f"--ipd {1000 * ipd_m:g}: an interpupillary distance is 40-80 mm (adults' mean 63); "
                         "give yours in millimetres, as an optician's PD")
    return ipd_m


def scaled_to_ipd(model: BlendshapeModel, ipd_m: float) -> BlendshapeModel:
    """`model` scaled about its landmarks' centre so its pupils are `ipd_m` metres apart: the size of the
    user's face, which from colour alone sets how far away the head is (a face 4 % smaller than the model's
    reads 4 % farther: 20 mm at half a metre). Weights do not change with the scale; the head's distance does."""
    s = checked_ipd(ipd_m) / pupil_distance(model)
    centre = model.landmark_positions().mean(axis=0)
    return replace(model, neutral=centre + s * (model.neutral - centre), deltas=s * model.deltas)
