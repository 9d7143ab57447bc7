"""Fitting the source model to one RGB-D frame: rigid head pose (6 DOF) and blendshape weights in [0, 1].

Terms: 2D landmark reprojection; 3D landmarks lifted from depth where it is valid; point-to-plane residuals
between sampled front-facing face vertices and the depth map (projective association); the pupils, where an eye
is open enough to show its pupil (`eyes.py`: the eyeLook shapes turn the eyeballs); a temporal prior and a small
sparsity prior on the weights. Each round takes a Gauss-Newton step on the pose, then one bounded linear
least-squares problem over the weights and the pose's increment together, from the precomputed deltas of the
landmarks and sampled points only (no full-mesh work). With the weights alone there, the pose held, a jaw that
opens and a head that nods (which move the lower landmarks alike) split each step's motion between them, and
jawOpen crept toward its value over the rounds: colour only, MediaPipe's points (`benchmarks/bench_webcam.py`'s
eight performances, their detections replayed, ad hoc) r(jawOpen) 0.79 at two rounds, 0.83 at four, 0.85 at
eight; solved together 0.86 at two and at four. With depth (`benchmarks/bench_tracker.py`, dlib's points,
four performances) 0.95 -> 0.98.

Colour only (no depth in the frame: a webcam, a video) the landmarks are all the evidence, and how their noise
is modelled decides what the weights can see. dlib's eye points err mostly together: on webcam-like frames an
eye's upper-lid points are off by 1.3-3.2 px, of which 0.9-2.7 px is one shift of the whole eye, while the lid
gap departs from its trend by 0.7 px. Weighed as independent 2 px errors a blink's 4 px change of the gap cost
less than the priors, and the fit never blinked (the template, performance 5: eyeBlink 0.00 where the truth was
1.0). Each eye's points are weighed as they err (`FitWeights.eye_px`, `eye_common_px`): over four webcam-like
performances r(eyeBlink) 0.41 / 0.61 -> 0.74 / 0.77, the MAE unchanged (ad hoc, `benchmarks/bench_webcam.py`
has the eight). With depth the same model cost the blinks (0.94 -> 0.82 on one performance: the predictor's
lids close half way, and weighed more they pull against the depth of the shut lid), so it is colour only.
On a shut eye the predictor's lids mostly stay apart (the template, performance 5: eyeBlink 0.04-0.34 where
the truth's eyes were shut): where the image shows no white in an eye's opening (`pupils.shut`) its facing lid
points are drawn together (`FitWeights.shut_px`), colour only too.

The two sides of the face are pulled together (`FitWeights.symmetry`) unless they already differ clearly, and each
pupil is read against where the pupil finder put it when the eyes looked ahead (`pupil_offsets`, learnt in the
calibration second). `benchmarks/bench_webcam.py`, both together, before and after: webcam-like, gaze 6.0° ->
4.6° median, r(mouthSmile) 0.77 / 0.92 -> 0.91 / 0.94, r(eyeBlink) 0.80 / 0.79 -> 0.84 / 0.83, MAE 0.037 ->
0.034; with depth r(eyeBlink) 0.84 / 0.83 -> 0.86 / 0.85, the rest as it was (gaze 4.1°). Apart (ad hoc, one
run's detections replayed, colour only): the offsets alone gaze 6.0° -> 4.6°, the pull alone the smiles and
blinks. A held one-sided smile of 0.7 (true landmarks, the template, colour only) reads 0.51 / 0.00 against
0.58 / 0.00 without the pull, a wink 0.95 / 0.00 against 0.96 / 0.00.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rgbd_retarget.keyshapes.landmarks import PARTS, dlib
from rgbd_retarget.keyshapes.method.closest import Surface
from rgbd_retarget.keyshapes.method.gradients import vertex_normals
from rgbd_retarget.keyshapes.method.landmark_motion import LID_PAIRS
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.keyshapes.source.eyes import Eyes, look_sides
from rgbd_retarget.keyshapes.source.ict import opaque_faces
from rgbd_retarget.tracking.capture.frames import Intrinsics

# Directions toward the camera in the model's frame (+z: the face looks at it), for the head straight, turned
# 20° either way and tilted 15° up and down: the poses a tracked face mostly holds.
VIEWS = Rotation.from_euler("yx", [[0, 0], [20, 0], [-20, 0], [0, 15], [0, -15]], degrees=True).apply([0, 0, 1])
PATCH = np.mgrid[-1:2, -1:2].reshape(2, 9)  # row and column offsets of a 3x3 patch
CORNERS = np.array([[42, 45], [36, 39]]) - 17  # each eye's corners (left, right) among the 51 landmarks


def against_corners(pupils: np.ndarray, seen: np.ndarray, placed: np.ndarray, corners: float) -> np.ndarray:
    """The pupils `(2,2)` (pixels) less `corners` of how far each eye's corners in the detected landmarks `seen`
    `(51,2)` sit from where the fitted head puts them, `placed` `(51,2)`: the pupil as the fit reads it."""
    return pupils - corners * (seen[CORNERS].mean(axis=1) - placed[CORNERS].mean(axis=1))


def pair_tie(k: int, pairs: np.ndarray, strength) -> np.ndarray:
    """The quadratic form `(k,k)` of `strength * (w_i - w_j)**2` summed over `pairs` `(p,2)` of weight indices
    (`strength` one number or one a pair): the pull that makes each pair move together."""
    i, j = np.asarray(pairs, dtype=int).reshape(-1, 2).T
    c = np.broadcast_to(np.asarray(strength, dtype=np.float64), i.shape)
    out = np.zeros((k, k))
    np.add.at(out, (i, i), c)
    np.add.at(out, (j, j), c)
    np.add.at(out, (i, j), -c)
    np.add.at(out, (j, i), -c)
    return out
EYE_POINTS = (PARTS["eye_left"], PARTS["eye_right"])  # each eye's six points among the 51
LIDS = np.array([(dlib(u), dlib(lo)) for u, lo in LID_PAIRS])  # upper and lower lid points facing each other
LID_EYE = np.array([0 if dlib(u) in EYE_POINTS[0] else 1 for u, _ in LID_PAIRS])  # their eye, as EYE_POINTS


@dataclass(frozen=True)
class FitWeights:
    """Noise scales (a residual of one scale costs 1) and prior strengths."""

    landmark_px: float = 2.0       # 2D landmark noise, pixels
    landmark_m: float = 0.003      # 3D landmark noise (depth at a landmark), metres
    plane_m: float = 0.0015        # point-to-plane noise, metres
    temporal: float = 100.0        # pull of the previous frame's weights (per weight, in units of one residual)
    temporal_fast: float = 10.0    # the same for the shapes a face moves fast (`fast`)
    fast: tuple = ("eyeBlink_L", "eyeBlink_R", "jawOpen")  # a blink is over in 150 ms, speech opens the jaw at 4 Hz
    sparsity: float = 24.0         # L1 pull toward 0 (per weight): a face uses a few shapes at a time, and
                                   # the landmarks' noise must not come out as a flutter of small weights
    # Shapes these measurements cannot see, held at 0: pupil size. Gaze shows in the pupils; where a frame has
    # none (no finder, an eye shut) the eyeLook shapes hold their last values, since seen through the lids
    # alone, which they also move, they would take the place of a blink or a squint.
    unobserved: tuple = ("PupilDilate_L", "PupilDilate_R")
    pupil_px: float = 1.5          # pupil noise, pixels
    temporal_gaze: float = 2.0     # gaze jumps in 40 ms saccades: the eyeLook shapes' pull of the last frame
    hold_gaze: float = 1e4         # ... and where the pupil is hidden (the eye shuts), their pull toward it
    conjugate: float = 20.0        # the eyes look the same way (a pull between the two eyes' weights for each
                                   # direction): each eye's pupil is a pixel or two of noise, together less
    sparsity_gaze: float = 3.0     # the eyeLook shapes' L1 pull: enough that a look up and a look down (which
                                   # move the lids apart and together) do not both come on, no more: at the
                                   # others' 24 a 10° look would read as 0
    outlier_m: float = 0.012       # depth associations farther than this are ignored
    samples: int = 300             # face vertices used by the depth term
    # colour only: an eye's six points err together (the predictor shifts the whole eye: 0.9-2.7 px) far more
    # than apart (the lid gap: 0.7 px about its trend); each eye's points are weighed with that noise, their
    # shared shift at `eye_common_px`, their departures from it at `eye_px` (None: as the other landmarks)
    eye_px: float | None = 0.6
    eye_common_px: float = 3.0
    # how much of the eye corners' offset from the fitted head a pupil is read against (`_gaze`): with depth the
    # head is fitted to 0.6° and the two are worth as much; from colour alone to 3-4°, and the corners more
    corners: float = 0.5
    corners_colour: float = 1.0
    # colour only: where the image says an eye is shut (`pupils.shut`), its lid points are drawn together with
    # this noise (pixels, at full certainty), well under `eye_px`: dlib's lids stay apart on a shut eye (None:
    # the image's word is not taken, nor MediaPipe's score's)
    shut_px: float | None = 0.3
    # ... and where the cue is MediaPipe's blink score (from `tracker.DOUBTED_BLINK` up), this, drawn tighter: its
    # lid points stay apart on a shut eye, and at 0.3 px a real wink the score puts at 1.0 read 0.74 (lp_d3's
    # left); at 0.1 px 0.90, the open eye beside it as before (0.16), real shut eyes 0.92-0.97 -> 0.96-1.00, the
    # open eyes' p95 0.42 -> 0.14 on the clip that looks down most (lp_d10); the synthetic blinks as they were
    shut_score_px: float | None = 0.1
    # a face mostly moves its two sides together, and a shape the detector's noise hides on one side (a smile's
    # far corner on a turned head, one eye's missed blink) shows on the other. Each left shape is pulled toward
    # its right twin with `symmetry` (units of one residual), weakened as they already differ by `asymmetry` or
    # more (a Cauchy weight on the difference): a wink or a one-sided smile, once read, is let be. The eyeLook
    # shapes have their own tie (`conjugate`)
    symmetry: float = 100.0
    asymmetry: float = 0.2
    # MediaPipe's scores against the person's rest (`face_mesh.ScoreLevels`), where the tracker has them: each
    # scored shape is pulled toward its score with this strength (units of one residual; None: not heard) but
    # the `unheard`, whose scores cost more than they bought (ad hoc, the synthetic performer, four
    # performances): the squints rise with smiles and blinks in MediaPipe's reading and took the blinks' place
    # (unheard, real shut eyes 0.82-0.96 -> 0.85-0.99 and the weights' MAE 0.055 -> 0.051)
    score_pull: float | None = 200.0
    unheard: tuple = ("eyeSquint_L", "eyeSquint_R", "cheekSquint_L", "cheekSquint_R", "mouthUpperUp_L",
                      "mouthUpperUp_R")


@dataclass
class Fit:
    rotation: np.ndarray
    translation: np.ndarray
    weights: np.ndarray
    residual_px: float = 0.0
    depth_points: int = 0
    iterations: int = 0


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products `(k,3)` (np.cross does the same with several times the overhead on short arrays)."""
    a0, a1, a2 = a.T
    b0, b1, b2 = b.T
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def pose_rows(p: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Jacobian rows `(k,6)` of `a·X` with respect to the pose increment (δθ, δt) in `R <- exp(δθ) R`,
    `t <- t + δt`, where X = R x + t and `p` = X − t: d(a·X) = (p × a)·δθ + a·δt."""
    return np.concatenate([cross(p, a), a], axis=1)


def point_rows(p: np.ndarray) -> np.ndarray:
    """`pose_rows` for the three axes of each point at once: the `(3k,6)` Jacobian of X = R x + t itself,
    [−[p]×, I] per point."""
    rows = np.zeros((len(p), 3, 6))
    rows[:, 0, 1], rows[:, 0, 2] = p[:, 2], -p[:, 1]
    rows[:, 1, 0], rows[:, 1, 2] = -p[:, 2], p[:, 0]
    rows[:, 2, 0], rows[:, 2, 1] = p[:, 1], -p[:, 0]
    rows[:, [0, 1, 2], [3, 4, 5]] = 1.0
    return rows.reshape(-1, 6)


def box_qp(h: np.ndarray, g: np.ndarray, x0: np.ndarray, max_steps: int = 50, lo=0.0, hi=1.0) -> np.ndarray:
    """min ½xᵀHx − gᵀx over lo ≤ x ≤ hi (H symmetric positive definite; each bound one number or one a
    variable, ±inf for none) by projected Newton (Bertsekas 1982), warm-started at `x0`.

    Each step holds the weights that sit on a bound and are pushed against it, takes the Newton step of the
    others (one small dense solve: 57 unknowns at most) and projects it back into the box, halving it until the
    cost falls. Once the right weights are held the step is exact, so it ends in a handful of steps where a
    projected-gradient method needs hundreds at this conditioning.
    """
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)

    def cost(v):
        return 0.5 * v @ h @ v - g @ v

    f = cost(x)
    tolerance = 1e-10 * (1.0 + np.abs(g).max())
    for _ in range(max_steps):
        grad = h @ x - g
        held = ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))
        free = ~held
        f_idx = np.flatnonzero(free)
        if np.abs(grad[f_idx]).max(initial=0.0) <= tolerance:
            break  # the optimality conditions hold: the last step was exact (no solve to learn it)
        d = np.zeros_like(x)
        d[f_idx] = -np.linalg.solve(h[f_idx[:, None], f_idx], grad[f_idx])
        step = 1.0
        while True:
            x_new = np.clip(x + step * d, lo, hi)
            f_new = cost(x_new)
            if f_new <= f + 1e-4 * grad @ (x_new - x) or step < 1e-6:
                break
            step *= 0.5
        if np.abs(x_new - x).max() < 1e-12:
            break
        x, f = x_new, f_new
    return x


class Fitter:
    """State-free fitting against a model: precomputes the landmark and sample-point bases once."""

    def __init__(self, model: BlendshapeModel, weights: FitWeights = FitWeights(), face_region: np.ndarray | None = None,
                 seed: int = 0, landmark_offsets: np.ndarray | None = None, gaze: bool = True,
                 pupil_offsets: np.ndarray | None = None):
        """`landmark_offsets` `(51,3)` (metres, model frame): where the detector's landmarks sit relative to the
        model's on this face (`calibration.landmark_offsets`); they move with the head, not the expression.
        `gaze` False: no pupils will come, the eyeLook shapes are held at 0. `pupil_offsets` `(2,3)` (metres,
        model frame): where the pupil finder puts each pupil looking ahead, relative to the model's
        (`calibration.pupil_offsets`)."""
        self.model, self.w = model, weights
        self.eyes = Eyes.of(model) if gaze else None
        sides = look_sides(model.names)
        unseen = np.isin(model.names, weights.unobserved) | ((sides >= 0) if self.eyes is None else False)
        self.active = np.flatnonzero(~unseen)  # the shapes fitted
        self.k = len(self.active)
        names = np.asarray(model.names)[self.active]
        self.temporal = np.where(np.isin(names, weights.fast), weights.temporal_fast, weights.temporal)
        self.unheard = np.isin(names, weights.unheard)
        self.gaze_eye = sides[self.active]  # which eye each fitted shape turns (0 left, 1 right, -1 neither)
        self.sparsity = np.where(self.gaze_eye >= 0, weights.sparsity_gaze, weights.sparsity)
        # the eyes' pairs of shapes that turn them the same way: up with up, the left eye out with the right in
        pairs = [(f"eyeLook{a}_L", f"eyeLook{b}_R") for a, b in (("Up", "Up"), ("Down", "Down"), ("Out", "In"),
                                                                   ("In", "Out"))]
        where = {n: i for i, n in enumerate(names)}
        tied = [(where[a], where[b]) for a, b in pairs if self.eyes is not None and a in where and b in where]
        self.tie = pair_tie(self.k, tied, weights.conjugate)
        self.mirrored = np.array([(i, where[n[:-2] + "_R"]) for i, n in enumerate(names)
                                  if n.endswith("_L") and not n.startswith("eyeLook") and n[:-2] + "_R" in where],
                                 dtype=int).reshape(-1, 2)
        if self.eyes is not None:
            self.pb = np.moveaxis(self.eyes.pupil_deltas[self.active], 0, 2)  # (2,3,k)
        self._offset(landmark_offsets, pupil_offsets)
        self.lb = np.moveaxis(model.landmark_deltas()[self.active], 0, 2)  # (51,3,k)
        region = np.flatnonzero(model.surface) if face_region is None else face_region
        normals = vertex_normals(model.neutral, model.faces)
        # Front-facing face vertices that nothing of the model hides from a camera in front of a turning head
        # (not the insides of the nostrils, lips and ears, nor the lids behind the lashes: the depth there is
        # of what stands in front, and each such sample pulls the face toward it), drawn with probability
        # growing with how far the key shapes move them: the eyelids and lips carry the expression, the
        # forehead mostly the pose; half the draw is uniform.
        front = region[normals[region, 2] > 0.3]
        front = front[Surface(model.neutral, opaque_faces(model)).unoccluded(model.neutral[front], VIEWS)]
        motion = np.linalg.norm(model.deltas[:, front], axis=2).sum(axis=0)
        p = 0.5 / len(front) + 0.5 * motion / motion.sum()
        rng = np.random.default_rng(seed)
        self.samples = np.sort(rng.choice(front, size=min(weights.samples, len(front)), replace=False, p=p / p.sum()))
        self.v0 = model.neutral[self.samples]
        self.vb = np.moveaxis(model.deltas[self.active][:, self.samples], 0, 2)  # (m,3,k)
        self.n0 = normals[self.samples]

    def with_offsets(self, landmark_offsets: np.ndarray | None = None,
                     pupil_offsets: np.ndarray | None = None) -> "Fitter":
        """This fitter with other landmark and pupil offsets (as `__init__` takes them), all else shared: a
        colour-only calibration changes only these, and building the fitter again (the depth samples' occlusion
        test) took 140-150 ms, a stall of a live session's frames where its calibration ends."""
        other = copy.copy(self)
        other._offset(landmark_offsets, pupil_offsets)
        return other

    def _offset(self, landmark_offsets, pupil_offsets) -> None:
        self.l0 = self.model.landmark_positions() + (0.0 if landmark_offsets is None else landmark_offsets)
        if self.eyes is not None:
            self.p0 = self.eyes.pupils + (0.0 if pupil_offsets is None else pupil_offsets)

    # --- geometry of the current estimate --------------------------------------------------------------

    def landmarks3d(self, w: np.ndarray) -> np.ndarray:
        """Landmarks `(51,3)` under the fitted weights `w (k,)` (the active shapes only)."""
        return self.l0 + self.lb @ w

    def points(self, w: np.ndarray) -> np.ndarray:
        """Sampled points `(m,3)` under the fitted weights `w (k,)`."""
        return self.v0 + self.vb @ w

    # --- residual blocks: (residuals r, jacobian wrt camera-space points dX) --------------------------

    @staticmethod
    def _project(x: np.ndarray, k: Intrinsics):
        z = x[:, 2]
        uv = np.stack([k.fx * x[:, 0] / z + k.cx, k.fy * x[:, 1] / z + k.cy], axis=1)
        j = np.zeros((len(x), 2, 3))
        j[:, 0, 0] = k.fx / z
        j[:, 0, 2] = -k.fx * x[:, 0] / z**2
        j[:, 1, 1] = k.fy / z
        j[:, 1, 2] = -k.fy * x[:, 1] / z**2
        return uv, j

    def _depth_pairs(self, x: np.ndarray, normals_cam: np.ndarray, depth: np.ndarray, k: Intrinsics):
        """Projective association: each sampled point meets the depth pixel it projects to. The plane's normal
        comes from the depth map where the four neighbours are measured, else from the model's vertex normal,
        so a single valid pixel among holes still counts.
        Returns indices of valid samples, target points q `(s,3)` and normals `(s,3)`."""
        h, wdt = depth.shape
        u = np.round(k.fx * x[:, 0] / x[:, 2] + k.cx).astype(int)
        v = np.round(k.fy * x[:, 1] / x[:, 2] + k.cy).astype(int)
        inside = (u >= 1) & (u < wdt - 1) & (v >= 1) & (v < h - 1) & (x[:, 2] > 0)
        facing = (normals_cam * x).sum(axis=1) < 0  # only vertices that face the camera can be seen
        idx = np.flatnonzero(inside & facing)
        u, v = u[idx], v[idx]
        z = depth[v, u]
        ok = z > 0  # holes are 0 or NaN: neither is > 0
        idx, u, v, z = idx[ok], u[ok], v[ok], z[ok]
        zr, zl, zd, zu = depth[v, u + 1], depth[v, u - 1], depth[v + 1, u], depth[v - 1, u]
        # the four neighbours back-projected, written out: X(u) = (u - cx)/fx, Y(v) = (v - cy)/fy
        xu, yv = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        q = k.unproject(u, v, z)
        du = np.stack([(xu + 1 / k.fx) * zr - (xu - 1 / k.fx) * zl, yv * (zr - zl), zr - zl], axis=1)
        dv = np.stack([xu * (zd - zu), (yv + 1 / k.fy) * zd - (yv - 1 / k.fy) * zu, zd - zu], axis=1)
        n = cross(du, dv)
        n /= np.sqrt((n * n).sum(axis=1, keepdims=True)) + 1e-12
        n *= -np.sign((n * q).sum(axis=1, keepdims=True))  # toward the camera
        measured = (zr > 0) & (zl > 0) & (zd > 0) & (zu > 0)
        n = np.where(measured[:, None], n, normals_cam[idx])
        return idx, q, n

    def lift_landmarks(self, uv: np.ndarray, depth: np.ndarray, k: Intrinsics):
        """3D landmarks `(51,3)` from the depth under each 2D landmark (median of a 3x3 patch), and a mask."""
        h, wdt = depth.shape
        u = np.clip(np.round(uv[:, 0]).astype(int), 1, wdt - 2)
        v = np.clip(np.round(uv[:, 1]).astype(int), 1, h - 2)
        patch = depth[v[:, None] + PATCH[0], u[:, None] + PATCH[1]]  # (51,9)
        count = (patch > 0).sum(axis=1)
        valid = count >= 2
        # median of the measured pixels: holes sort first as zeros, so the middle of the rest is at
        # 9 - count + count // 2 (the upper median; np.nanmedian costs ten times more on 51 rows)
        ordered = np.sort(np.where(patch > 0, patch, 0.0), axis=1)
        z = np.where(valid, ordered[np.arange(len(uv)), np.minimum(9 - count + count // 2, 8)], 0.0)
        return k.unproject(uv[:, 0], uv[:, 1], z), valid

    def _near(self, x: np.ndarray, lifted: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """The lifted 3D landmarks close enough to the model's to trust (depth at a landmark can hit the
        background or an eye socket)."""
        return ok & (np.linalg.norm(x - np.where(ok[:, None], lifted, x), axis=1) < 3 * self.w.outlier_m)

    # --- the fit ----------------------------------------------------------------------------------------

    def _gaze(self, w, pull, temporal, shown, pupils, uv, uvp, r, t, k, corners: float) -> np.ndarray:
        """The eyeLook weights `(g,)` from the pupils alone, the two eyes pulled to look the same way; where a
        pupil does not show, its eye's weights hold (`temporal` the pulls' strengths, `pull` their sum times
        where each pulls to).

        A pixel of error under the pupil is 3° of gaze at half a metre. Each pupil is taken where it is seen,
        less `corners` of how far its eye's corners sit from where the fit puts them: the corners alone carry
        the detector's errors (up to 5 px on a smile), the fitted head alone its pose's. With depth, on the
        benchmark's eight performances (ad hoc): gaze 4.7° median / 15.8° p95 at a half, 4.8° / 15.1° against
        the fitted head alone, 4.8° / 18.5° against the corners alone."""
        gaze = self.gaze_eye >= 0
        h = np.diag(temporal[gaze]) + self.tie[np.ix_(gaze, gaze)]
        g = pull[gaze] - 0.5 * self.sparsity[gaze]
        if shown.any():
            pb = r @ self.pb[..., gaze]  # (2,3,g) camera-space pupil motion
            xp = self.p0 @ r.T + t + pb @ w[gaze]
            uvq, jq = self._project(xp, k)
            seen = np.repeat(shown, 2)
            ap = seen[:, None] * (jq @ pb).reshape(-1, gaze.sum()) / self.w.pupil_px
            moved = against_corners(pupils[0], uv, uvp, corners) - uvq
            bp = seen * moved.ravel() / self.w.pupil_px + ap @ w[gaze]
            h, g = h + ap.T @ ap, g + ap.T @ bp
        return box_qp(h, g, w[gaze])

    def _symmetry(self, w: np.ndarray, cfg: FitWeights) -> np.ndarray:
        """The pull `(k,k)` between each left shape and its right twin, weakened where they already differ."""
        left, right = self.mirrored.T
        return pair_tie(self.k, self.mirrored, cfg.symmetry / (1.0 + ((w[left] - w[right]) / cfg.asymmetry) ** 2))

    @staticmethod
    def _eye_whitening(cfg: FitWeights):
        """The map of residuals (or Jacobian rows) `(102, ...)`, already divided by each point's own noise, to
        independent units where each eye's six points share an error of `eye_common_px` on each axis: its
        mean over the eye shrinks by β = 1/√(1 + 6 (eye_common_px / eye_px)²), the departures from it stay
        (the inverse square root of the compound-symmetric covariance σ²I + σ_c²11ᵀ)."""
        beta = 1.0 / np.sqrt(1.0 + 6 * (cfg.eye_common_px / cfg.eye_px) ** 2)

        def whiten(x):
            out = np.array(x, dtype=np.float64).reshape(51, 2, -1)
            for e in EYE_POINTS:
                out[e] -= (1 - beta) * out[e].mean(axis=0)
            return out.reshape(np.shape(x))

        return whiten

    def _pose_blocks(self, p, jp, px, whiten, use3d, turned, normals):
        """The pose increment's Jacobian `(·,6)`, block by block in the order the fit stacks its residuals: the
        2D landmarks (`p` = X − t `(51,3)`, `jp` their projections' Jacobians, `px` their noise, whitened), the
        lifted 3D landmarks `use3d`, the depth samples `turned` (R x `(s,3)`) along their `normals`; and the 2D
        block as it was before its noise `(51,2,6)` (the lids' rows are its differences)."""
        turn = np.stack([pose_rows(p, jp[:, 0]), pose_rows(p, jp[:, 1])], axis=1)
        blocks = [whiten(turn.reshape(-1, 6) / px[:, None])]
        if use3d.any():
            blocks.append(point_rows(p[use3d]) / self.w.landmark_m)
        if len(turned):
            blocks.append(pose_rows(turned, normals) / self.w.plane_m)
        return blocks, turn

    def initial_pose(self, uv: np.ndarray, k: Intrinsics, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose from the 2D landmarks alone (PnP on the current shape), with the model's face toward the camera."""
        from rgbd_retarget.render.camera import MODEL_TO_CAMERA

        obj = self.landmarks3d(w)
        r0 = MODEL_TO_CAMERA
        rvec0, _ = cv2.Rodrigues(r0)
        size = np.ptp(obj[:, 0])
        z0 = k.fx * size / max(np.ptp(uv[:, 0]), 1.0)
        centre = uv.mean(axis=0)
        t0 = k.unproject(centre[0], centre[1], z0) - r0 @ obj.mean(axis=0)
        ok, rvec, tvec = cv2.solvePnP(obj, uv, k.matrix(), None, rvec0, t0.reshape(3, 1), useExtrinsicGuess=True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return r0, t0
        return cv2.Rodrigues(rvec)[0], tvec.ravel()

    def fit(self, uv: np.ndarray, depth: np.ndarray | None, k: Intrinsics, rotation=None, translation=None,
            previous=None, outer: int = 2, pose_steps: int = 1, spread: np.ndarray | None = None,
            pupils: tuple | None = None, held=None, scores: np.ndarray | None = None) -> Fit:
        """Fit pose and weights to 51 landmarks `uv (51,2)` (dlib 17-67) and a depth map (or None). `previous`
        and the result's weights are the model's `(n_shapes,)`; the unobserved shapes come back 0. `spread`
        `(51,)` (pixels): the detector's doubt about each landmark, added to `landmark_px` in quadrature (a
        point the predictor puts in different places from different framings of the face is worth less).
        `pupils`: (pupils `(2,2)` pixels, how much each shows `(2,)` in [0, 1]), eyes left and right. `held`
        `(n_shapes,)`: the gaze an eye whose pupil does not show holds (its eyeLook entries; default `previous`).
        `scores` `(n_shapes,)`: a further observation of each weight in [0, 1] (NaN: none), pulled toward with
        `FitWeights.score_pull`."""
        cfg = self.w
        shown = np.zeros(2) if pupils is None or self.eyes is None else np.clip(pupils[1], 0, 1)
        spread = np.zeros(len(uv)) if spread is None else np.asarray(spread, dtype=np.float64)
        if depth is not None and not (depth > 0).any():  # all holes (0 or NaN: every test below is `> 0`)
            depth = None
        sealed = (np.clip(pupils[2], 0, 1) if depth is None and cfg.shut_px is not None and pupils is not None
                  and len(pupils) > 2 else np.zeros(2))
        noise = np.hypot(cfg.landmark_px, spread)
        eyes = depth is None and cfg.eye_px is not None
        if eyes:
            for e in EYE_POINTS:
                noise[e] = np.hypot(cfg.eye_px, spread[e])
        px = np.repeat(noise, 2)  # per coordinate (u0, v0, u1, ...)
        whiten = self._eye_whitening(cfg) if eyes else (lambda x: x)
        w_prev = np.zeros(self.k) if previous is None else np.asarray(previous, dtype=np.float64)[self.active]
        w_held = w_prev if held is None else np.asarray(held, dtype=np.float64)[self.active]
        temporal, pull = self.temporal.copy(), self.temporal * w_prev
        for e in (0, 1):
            eye, hold = self.gaze_eye == e, cfg.hold_gaze * (1 - shown[e])
            temporal[eye] = cfg.temporal_gaze + hold
            pull[eye] = cfg.temporal_gaze * w_prev[eye] + hold * w_held[eye]
        if scores is not None and cfg.score_pull is not None:
            heard = np.asarray(scores, dtype=np.float64)[self.active]
            heard = np.isfinite(heard) & (self.gaze_eye < 0) & ~self.unheard, np.nan_to_num(heard)
            temporal[heard[0]] += cfg.score_pull
            pull[heard[0]] += cfg.score_pull * heard[1][heard[0]]
        w = w_prev.copy()
        if rotation is None:
            rotation, translation = self.initial_pose(uv, k, w)
        r, t = np.array(rotation, dtype=np.float64), np.array(translation, dtype=np.float64)
        lifted, lifted_ok = (self.lift_landmarks(uv, depth, k) if depth is not None
                             else (np.zeros((len(uv), 3)), np.zeros(len(uv), bool)))
        n_pairs = 0
        for _ in range(outer):
            # the shape is fixed until this round's weight step: its points, and one projective association,
            # serve all the pose steps
            lm, pts = self.landmarks3d(w), self.points(w)
            idx, q, n = np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3))
            if depth is not None:
                xs = pts @ r.T + t
                idx, q, n = self._depth_pairs(xs, self.n0 @ r.T, depth, k)
                keep = np.abs(((xs[idx] - q) * n).sum(axis=1)) < cfg.outlier_m
                idx, q, n = idx[keep], q[keep], n[keep]
                n_pairs = len(idx)
            # -- pose: Gauss-Newton on (δθ, δt), R <- exp(δθ) R
            for _ in range(pose_steps):
                x = lm @ r.T + t
                uvp, jp = self._project(x, k)
                use3d = self._near(x, lifted, lifted_ok)
                turned = pts[idx] @ r.T
                rows_j, _ = self._pose_blocks(x - t, jp, px, whiten, use3d, turned, n)
                rows_r = [whiten((uvp - uv).ravel() / px)]
                if use3d.any():
                    rows_r.append((x[use3d] - lifted[use3d]).ravel() / cfg.landmark_m)
                if len(idx):
                    rows_r.append(((turned + t - q) * n).sum(axis=1) / cfg.plane_m)
                jac = np.concatenate(rows_j)
                res = np.concatenate(rows_r)
                delta = np.linalg.solve(jac.T @ jac + 1e-6 * np.eye(6), -jac.T @ res)
                r = cv2.Rodrigues(delta[:3])[0] @ r
                t = t + delta[3:]
            # -- the weights, bounded to [0, 1], and the pose's increment with them (the module's docstring)
            x = lm @ r.T + t
            uvp, jp = self._project(x, k)
            rb = r @ self.lb  # (51,3,k) camera-space landmark deltas
            proj = jp @ rb  # (51,2,k) image motion of each landmark per weight
            use3d = self._near(x, lifted, lifted_ok)
            blocks_p, turn = self._pose_blocks(x - t, jp, px, whiten, use3d, pts[idx] @ r.T, n)
            a2 = whiten(proj.reshape(-1, self.k) / px[:, None])
            blocks_a = [a2]
            blocks_b = [whiten((uv - uvp).ravel() / px) + a2 @ w]
            if use3d.any():
                blocks_a.append(rb[use3d].reshape(-1, self.k) / cfg.landmark_m)
                blocks_b.append((lifted[use3d] - (self.l0[use3d] @ r.T + t)).ravel() / cfg.landmark_m)
            if len(idx):
                blocks_a.append(((n @ r)[:, None, :] @ self.vb[idx])[:, 0] / cfg.plane_m)  # nᵀ R VB
                blocks_b.append(((q - (self.v0[idx] @ r.T + t)) * n).sum(axis=1) / cfg.plane_m)
            if sealed.any():  # a shut eye's upper and lower lid points meet
                scale = np.repeat(sealed[LID_EYE] / cfg.shut_px, 2)[:, None]
                a_lid = scale * (proj[LIDS[:, 0]] - proj[LIDS[:, 1]]).reshape(-1, self.k)
                blocks_a.append(a_lid)
                blocks_p.append(scale * (turn[LIDS[:, 0]] - turn[LIDS[:, 1]]).reshape(-1, 6))
                blocks_b.append(-scale[:, 0] * (uvp[LIDS[:, 0]] - uvp[LIDS[:, 1]]).ravel() + a_lid @ w)
            a = np.concatenate(blocks_a)
            a_pose = np.concatenate(blocks_p)
            b = np.concatenate(blocks_b)
            rest = np.ones(self.k, bool)
            if self.eyes is not None:
                # gaze first, from the pupils alone: the lids, which the eyeLook shapes move too, then see it
                # fixed, so a closing lid cannot be read as a look down (nor a look down as a blink). Solved
                # together (ad hoc, one performance): r(blink) 0.85/0.74 and eyeLookDown off by 0.74 in blinks;
                # so, 0.91/0.91 and 0.33
                rest = self.gaze_eye < 0
                w[~rest] = self._gaze(w, pull, temporal, shown, pupils, uv, uvp, r, t, k,
                                      cfg.corners if depth is not None else cfg.corners_colour)
                b = b - a[:, ~rest] @ w[~rest]
                a = a[:, rest]
            a = np.concatenate([a_pose, a], axis=1)  # the pose's six columns first, unbounded
            h = a.T @ a + np.diag(np.r_[np.full(6, 1e-6), temporal[rest]])
            if cfg.symmetry:
                h[6:, 6:] += self._symmetry(w, cfg)[np.ix_(rest, rest)]
            g = a.T @ b + np.r_[np.zeros(6), pull[rest] - 0.5 * self.sparsity[rest]]
            step = box_qp(h, g, np.r_[np.zeros(6), w[rest]], lo=np.r_[np.full(6, -np.inf), np.zeros(rest.sum())])
            w[rest] = step[6:]
            r = cv2.Rodrigues(step[:3])[0] @ r
            t = t + step[3:6]
        x = self.landmarks3d(w) @ r.T + t
        uvp, _ = self._project(x, k)
        weights = np.zeros(self.model.n_shapes)
        weights[self.active] = w
        return Fit(r, t, weights, float(np.sqrt(((uvp - uv) ** 2).sum(axis=1).mean())), n_pairs, outer)
