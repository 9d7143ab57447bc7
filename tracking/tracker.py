"""The tracker: frames in, head pose and blendshape weights out, one JSON-ready record per frame.

Detect over the whole frame only when the face is lost; otherwise the shape predictor starts from a face box
carried along by the last fitted head pose, and a detection confined to the region around it confirms now and
then that the face is still there.
The fitter warm-starts from the previous frame; One Euro filters smooth weights and pose. A frame with no face
eases the weights back to neutral. Duplicated frames repeat the last result; frames older than the last one
are fitted on their own without touching the tracker's state. With calibration on, the first tracked second
(a neutral face) is collected, the user's neutral and key shapes are made from it (`calibration.py`), and from
then on the tracker fits that model: in the same call, or, with `background`, in a thread while tracking goes on
with the template.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from rgbd_retarget.keyshapes.arkit import ARKIT_52
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.keyshapes.source.eyes import Eyes, look_sides
from rgbd_retarget.tracking.capture.frames import RGBDFrame

from .calibration import (CalibrationOptions, NeutralObservations, calibrated_model, fit_neutral, landmark_offsets,
                          mouth_offsets, pupil_offsets, scaled_to_ipd)
from .detector import Dlib68, FaceFinder
from .face_mesh import BLINKS, SCORE_FLOORS, SCORE_TOPS, FaceMesh, ScoreLevels, arkit_columns, model_scores
from .filters import OneEuro
from .fitter import FitWeights, Fitter
from .pupils import SEEN_WHOLE, ShutCue, pupil_finder


@dataclass(frozen=True)
class TrackerOptions:
    """Filter and recovery settings (One Euro: `min_cutoff` Hz at rest, `beta` opening with speed)."""

    weights_min_cutoff: float = 30.0  # blinks last ~150 ms and speech moves the jaw at ~4 Hz: lower cut-offs flatten them
    weights_beta: float = 5.0
    pose_min_cutoff: float = 10.0
    pose_beta: float = 20.0
    lost_decay: float = 0.8        # weights multiply by this each frame without a face
    # a worse fit than this means the landmarks drifted: detect again. In pixels, or in eye spans (outer corner
    # to outer corner in the image), whichever allows more: a near face's fit errs by more pixels (MediaPipe's
    # points on a 100 px eye span, lp_d18: 6.3 px median, 8.0 at most; at 8 px alone a face twice as near was lost)
    max_residual_px: float = 8.0
    max_residual_span: float = 0.12
    confirm_every: int = 10        # while tracking, confirm the face with the detector every this many frames (0: never)
    box_memory: int = 30           # the face box is the mean of up to this many detections' places
    # an eye whose pupil hides (a blink) holds the gaze it had when its pupil last showed whole, for up to this
    # long, not the last frame's, read while the lid already covered the pupil's top (a look down); 0: the last
    blink_hold_s: float = 0.3


class FaceBox:
    """Where the shape predictor looks, frame by frame: the detector over the whole frame when the face is lost;
    while tracking, a box carried along with the fitted head, and every `confirm_every` frames a detection
    around it that confirms the face is still there (and teaches the box where detections sit). The box sits
    where the detections put it, on average, relative to the bounds of the neutral landmarks under the fitted
    pose. It follows the pose, not the predictor's own points, which would feed back (a box a little too big
    gives points a little too spread, and a bigger box again) and stretch it with an open mouth; and it is an
    average because dlib's boxes come in coarse steps of place and size, whose jumps would come out as
    expression."""

    def __init__(self, options: TrackerOptions):
        self.options = options
        self.reset()

    def reset(self) -> None:
        self.face2d = None  # the neutral landmarks under the last fitted pose, in the image, while tracking
        self.new_box = None  # a detection whose place relative to the fit is still to be learnt
        self.since_detect = self.detections = 0
        self.offset = np.array([-0.1, -0.1, 0.1, 0.1])

    def find(self, detector, gray: np.ndarray):
        """The box `(left, top, right, bottom)` to run the predictor on, or None where there is no face."""
        if self.face2d is None:
            # a face found again keeps the place its box learnt: one detection's place alone, on a face not at
            # rest, put the points elsewhere (a tracker started again mid-performance erred 0.031 against 0.015)
            found = detector.find(gray)
            self.new_box = None if found is None else found[0]
            self.since_detect = 0
            return self.new_box
        box = self._around(self.face2d)
        self.since_detect += 1
        every = self.options.confirm_every
        if every and self.since_detect >= every:
            # the detection says the face is still there and where its box sits (learnt in `follow`); the
            # predictor keeps the carried box: dlib's own sat 7-16 % of a width away from it on a test sequence,
            # and the points jumped with it every tenth frame (a lid's place with them, a blink read or missed)
            self.since_detect = 0
            found = detector.find_near(gray, box)
            if found is None:
                self.new_box = None
                return None
            self.new_box = found[0]
        return box

    def follow(self, face2d: np.ndarray | None) -> None:
        """The fitted head's neutral landmarks in the image `(51,2)`, or None where the face was lost; after a
        detection, learn where its box sits relative to them."""
        self.face2d = face2d
        if face2d is None:
            self.new_box = None
            return
        if self.new_box is not None:
            lo, hi = face2d.min(axis=0), face2d.max(axis=0)
            offset = (np.asarray(self.new_box, dtype=float) - np.r_[lo, hi]) / np.tile(hi - lo, 2)
            n = min(self.detections, self.options.box_memory)
            self.offset = (n * self.offset + offset) / (n + 1)
            self.detections += 1
            self.new_box = None

    def _around(self, points: np.ndarray):
        lo, hi = points.min(axis=0), points.max(axis=0)
        return tuple(np.r_[lo, hi] + self.offset * np.tile(hi - lo, 2))


# A blink score (against the person's range) this high is taken whether or not a pupil is found; one this low or
# lower, only as far as the pupil is hidden; between, in proportion. As the shut-eye cue (the lid points drawn
# together, `FitWeights.shut_score_px`) a score counts only above the doubted level, from nothing there to full
# at 1: the open eye beside a wink reads 0.1-0.3 and must not be drawn shut
SURE_BLINK, DOUBTED_BLINK = 0.9, 0.6


# MediaPipe's landmarker is shown only the held face's region, so that it keeps to the face it follows
# (`Detection._nearest`): its points' box grown on each side by this much of its larger side, the rest of the
# frame grey. The landmarker crops a square 1.5 times the face's larger side around it (0.25-0.35 of it beyond
# the points' box): at 0.3 of each side the synthetic performer's weights moved (in test_tracker's no-face test
# their sum 0.23 -> 0.19; at 0.5, as without the grey). A face dlib's detector found is shown as its box grown
# by `FOUND_REACH`, which must leave out the face the landmarker had
HELD_REACH, FOUND_REACH = 0.5, 0.15
# a face found anew is the nearest unless dlib's detector finds one elsewhere whose box is this many times as
# wide as MediaPipe's points (on one face the two are about as wide)
NEARER = 1.2


def _region(lo, hi, reach: float = HELD_REACH):
    """The box `lo`-`hi` grown by `reach` of its larger side on each side `(left, top, right, bottom)`."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    grow = reach * (hi - lo).max()
    return (*(lo - grow), *(hi + grow))


class Detection:
    """The camera's half of tracking: the face box, the 68 points and their spread, the pupils. The tracker
    runs one in its own process; `tracking.process` runs it in a process of its own beside the fit."""

    def __init__(self, detector=None, pupils="disc", options: TrackerOptions = TrackerOptions()):
        """`detector`: a `LandmarkDetector`, None or "dlib" (`Dlib68`), or the path of MediaPipe's Face
        Landmarker model (`face_mesh.FaceMesh`: its points mapped onto the model's 51, its scores the shut-eye
        cue and the weights' further observation). `pupils` finds the pupils between either's eye points."""
        self.detector, self.pupils = detector, pupil_finder(pupils)
        self.mesh = self.mesh_path = None
        if isinstance(detector, (str, Path)) and detector != "dlib":
            self.mesh_path, self.detector = detector, None
        elif detector == "dlib":
            self.detector = None
        self.shut = ShutCue()  # each eye's open level, the session's
        self.box = FaceBox(options)
        self.held = None  # MediaPipe's: the region of the face it follows (None: none yet, or lost)
        self.finder = None

    def learnt(self) -> dict:
        """What this detection has learnt of the person over the session (each eye's open level, the scores'
        range, where the detector's box sits on the face): a restarted process takes it up with `relearn`
        rather than learning it again from the frames after the restart, whose first `settle` read nothing."""
        state = {"shut": np.array(self.shut.seen).reshape(-1, 2),
                 "box": (self.box.offset.copy(), self.box.detections)}
        if self.mesh is not None:  # the rows seen so far (a few kB early in a session, 370 kB once the window fills)
            levels = self.levels
            state["levels"] = (levels.seen[: max(min(levels.count, len(levels.seen)), levels.settle)].copy(),
                               levels.count)
        return state

    def relearn(self, state: dict) -> None:
        self.prepare()
        self.shut.seen.extend(state["shut"])
        self.box.offset, self.box.detections = state["box"]
        if "levels" in state and self.mesh is not None:
            seen, self.levels.count = state["levels"]
            self.levels.seen[: len(seen)] = seen

    @property
    def gaze(self) -> bool:
        """Whether pupils come with the landmarks."""
        return self.pupils is not None

    def prepare(self) -> None:
        """Load the detector now (most of a second), not on the first frame: a live session would drop the
        frames that arrive meanwhile."""
        if self.mesh_path is not None:
            if self.mesh is None:
                self.mesh = FaceMesh(self.mesh_path)
                self.levels = ScoreLevels(SCORE_TOPS, SCORE_FLOORS)
        elif self.detector is None:
            self.detector = Dlib68()

    def __call__(self, gray: np.ndarray, timings: dict, timestamp_ns: int = 0):
        """(points `(68,2)`, spread `(51,)`, eyes or None, scores or None), or None where no face is found; the
        eyes: pupils `(2,2)`, how much each shows `(2,)` and how surely each eye is shut `(2,)` (`pupils.shut`);
        the scores: MediaPipe's 52 against the person's own range (`ScoreLevels`, ARKit's order). `timings` gets
        the stages' milliseconds."""
        self.prepare()
        if self.mesh is not None:
            return self._mesh(gray, timings, timestamp_ns)
        t = time.perf_counter()
        box = self.box.find(self.detector, gray)
        timings["detect"] = 1000 * (time.perf_counter() - t)
        if box is None:
            return None
        t = time.perf_counter()
        points, spread = self.detector.landmarks_with_spread(gray, box)
        timings["landmarks"] = 1000 * (time.perf_counter() - t)
        found = None
        if self.pupils is not None:
            t = time.perf_counter()
            found = (*self.pupils.find(gray, points), self.shut(gray, points))
            timings["pupils"] = 1000 * (time.perf_counter() - t)
        return points, spread[17:], found, None

    def _nearest(self, gray: np.ndarray, timestamp_ns: int, seen):
        """`seen`, MediaPipe's answer where it has just found a face, or the nearest face's: the landmarker
        follows the face it found, which need not be the nearest (a real clip beside a copy of itself at half
        size: it took the small one, in every frame). Where dlib's detector finds a face `NEARER` times as
        wide elsewhere, the landmarker is shown that one's region alone: it loses the face it had in a frame
        and finds the other in the next (each given the next millisecond)."""
        if self.finder is None:
            self.finder = FaceFinder()
        found = self.finder.find(gray)
        if found is None:
            return seen

        def inside(lo, hi, box) -> bool:  # the middle of `lo`-`hi` in `box` (left, top, right, bottom)
            (u, v), (left, top, right, bottom) = (np.asarray(lo) + hi) / 2, box
            return left <= u <= right and top <= v <= bottom

        box, (lo, hi) = found[0], (seen[0].min(axis=0), seen[0].max(axis=0))
        if inside(box[:2], box[2:], (*lo, *hi)) or box[2] - box[0] < NEARER * (hi[0] - lo[0]):
            return seen
        keep = _region(box[:2], box[2:], FOUND_REACH)
        for _ in range(2):
            again = self.mesh.observe(gray, timestamp_ns, keep)
            if again is not None and inside(again[0].min(axis=0), again[0].max(axis=0), keep):
                return again
        return seen

    def _mesh(self, gray: np.ndarray, timings: dict, timestamp_ns: int):
        t = time.perf_counter()
        seen = self.mesh.observe(gray, timestamp_ns, self.held)
        if seen is not None and self.held is None:
            seen = self._nearest(gray, timestamp_ns, seen)
        timings["landmarks"] = 1000 * (time.perf_counter() - t)
        if seen is None:
            self.held = None
            return None
        mesh, raw = seen
        self.held = _region(mesh.min(axis=0), mesh.max(axis=0))
        points = np.vstack([np.full((17, 2), np.nan), self.mesh.map51 @ mesh])
        scores = self.levels(np.array([raw.get(n, np.nan) for n in ARKIT_52]))
        eyes = None
        if self.pupils is not None:
            t = time.perf_counter()
            pupils, shown = self.pupils.find(gray, points)
            blinks = np.nan_to_num(scores[list(BLINKS)])
            # MediaPipe's blinks rise as the eyes look down too (read 0.4-0.7 through the synthetic performer's
            # look down, its pupils in full view): an eye whose pupil shows is as open as it shows, unless the
            # score is sure (the pupil finder finds a dark disc between the shut lids of one frame in a few,
            # where the score reads 0.9 and more). Over bench_webcam's eight (detections replayed, ad hoc)
            # r(eyeBlink) 0.79 / 0.82 -> 0.92 / 0.92, the look-down performance's 0.57 / 0.63 -> 0.88 / 0.88;
            # the pupil's word taken at every score, 0.89 / 0.90 (performance 9's left eye 0.88 -> 0.80)
            unsure = np.clip((SURE_BLINK - blinks) / (SURE_BLINK - DOUBTED_BLINK), 0.0, 1.0)
            scores[list(BLINKS)] = blinks * (1.0 - np.clip(shown, 0.0, 1.0) * unsure)
            shut = np.clip((scores[list(BLINKS)] - DOUBTED_BLINK) / (1.0 - DOUBTED_BLINK), 0.0, 1.0)
            eyes = (pupils, shown, shut)
            timings["pupils"] = 1000 * (time.perf_counter() - t)
        return points, np.zeros(51), eyes, scores


class Tracker:
    def __init__(self, model: BlendshapeModel, detector=None, fit_weights: FitWeights = FitWeights(),
                 options: TrackerOptions = TrackerOptions(), face_region: np.ndarray | None = None,
                 calibration: CalibrationOptions | None = None, background: bool = False,
                 pupils="disc", ipd_m: float | None = None):
        """`calibration` None tracks with `model` as it is; otherwise the user's own model is made from the first
        `calibration.seconds` of tracked frames (`background`: in a thread, for live sessions). `pupils` finds
        the pupils for the gaze: a `PupilFinder` or what `pupils.pupil_finder` makes one of ("disc", a network's
        .onnx path; None: no gaze, the eyeLook shapes stay 0). `ipd_m`: the user's interpupillary distance
        (metres): the model is scaled to it (`calibration.scaled_to_ipd`), which fixes the head's distance from
        colour alone."""
        model = model if ipd_m is None else scaled_to_ipd(model, ipd_m)
        self.template = model
        self.options = options
        self._look_eye = look_sides(model.names)
        self.detection = Detection(detector, pupils, options)
        self.gaze = self.detection.gaze
        if self.detection.mesh_path is not None and fit_weights.shut_px is not None:
            # the shut-eye cue is MediaPipe's score, not the image's (`shut_px` None: no cue from either)
            fit_weights = replace(fit_weights, shut_px=fit_weights.shut_score_px)
        self.fit_weights, self.face_region = fit_weights, face_region
        self.fitter = None
        self._use(model)
        self.calibration, self.background = calibration, background
        self.observations = None
        if calibration is not None:
            region = np.flatnonzero(model.surface) if face_region is None else face_region
            self.observations = NeutralObservations(model, region, calibration)
        self.calibrated = None  # (the user's model, the detector's landmark offsets) once made; set from the thread
        self.calibration_s = None
        self._first_ns = None
        self.reset()

    def prepare(self) -> None:
        """Load the detector now (see `Detection.prepare`)."""
        self.detection.prepare()

    def resume(self, calibrated: tuple) -> None:
        """Go on with a calibration made earlier (the user's model, the detector's landmark offsets), as a
        restarted tracker process does, instead of collecting a new one."""
        self.calibrated, self.observations = calibrated, None
        self._use(*calibrated)

    def _use(self, model: BlendshapeModel, landmark_offsets: np.ndarray | None = None,
             pupil_offsets: np.ndarray | None = None) -> None:
        self.model = model
        self._scored = arkit_columns(model.names)  # each shape's MediaPipe score, where it has one
        if self.fitter is not None and self.fitter.model is model:  # a colour-only calibration: the offsets alone
            self.fitter = self.fitter.with_offsets(landmark_offsets, pupil_offsets)
        else:
            self.fitter = Fitter(model, self.fit_weights, face_region=self.face_region,
                                 landmark_offsets=landmark_offsets, gaze=self.gaze, pupil_offsets=pupil_offsets)
        self.eyes = self.fitter.eyes or Eyes.of(model)  # gaze is reported even where it is not fitted

    def _calibrate(self, frame: RGBDFrame, fit, uv: np.ndarray, pupils=None) -> None:
        """Collect neutral frames, then make the user's model (once) and switch the fitter to it."""
        if self.calibrated is not None and self.model is not self.calibrated[0]:
            self._use(*self.calibrated)  # made in the background since the last frame
        if self.observations is None or frame.depth is None:
            return
        self._first_ns = frame.timestamp_ns if self._first_ns is None else self._first_ns
        if (frame.timestamp_ns - self._first_ns) * 1e-9 < self.calibration.seconds:
            self.observations.add(frame, fit.rotation, fit.translation, image_landmarks=uv, pupils=pupils)
            return
        observations, self.observations = self.observations, None
        if observations.frames == 0:  # colour only: no depth to bend the neutral by; the mouth's habit still
            if observations.views:
                self.calibrated = (self.template, mouth_offsets(self.template, observations),
                                   pupil_offsets(self.template, observations, self.fit_weights.corners_colour))
                self._use(*self.calibrated)
            return

        def make():
            t = time.perf_counter()
            model = calibrated_model(self.template, fit_neutral(self.template, observations))
            self.calibrated = (model, landmark_offsets(model, observations),
                               pupil_offsets(model, observations, self.fit_weights.corners))
            self.calibration_s = time.perf_counter() - t

        if self.background:
            threading.Thread(target=make, name="calibration", daemon=True).start()
        else:
            make()
            self._use(*self.calibrated)

    def reset(self) -> None:
        o = self.options
        self.weights = np.zeros(self.model.n_shapes)
        self.rotation = self.translation = None
        self.detection.box.reset()
        self.open_gaze, self.open_at = np.zeros(self.model.n_shapes), np.full(2, -np.inf)
        self.last = None
        self.f_weights = OneEuro(o.weights_min_cutoff, o.weights_beta)
        self.f_pose = OneEuro(o.pose_min_cutoff, o.pose_beta)

    def track(self, frame: RGBDFrame, landmarks: np.ndarray | None = None, gray: np.ndarray | None = None,
              detected=None) -> dict:
        """One record: {"frame", "timestamp_ns", "status", "pose": {"R", "t"}, "weights", "landmarks2d",
        "timings_ms"}. `landmarks` (68 or 51 points) skips the detector (for ground-truth tests); `gray`, the
        colour image already made grey (all the detector reads of it), saves making it again; `detected`, what
        a `Detection` elsewhere found in this frame (`(found, timings)`; found None: no face), skips it too."""
        start = time.perf_counter()
        if self.last is not None and frame.timestamp_ns == self.last["timestamp_ns"]:
            return {**self.last, "frame": frame.index, "timings_ms": {"total": 0.0}}
        stale = self.last is not None and frame.timestamp_ns < self.last["timestamp_ns"]
        timings = {}
        spread = pupils = seen = scores = None
        # while calibration collects the neutral face the eyes look ahead, not fitted: a pupil misread there (a
        # head turned far, a lid low) would bend the lids' landmark offsets it learns; what the finder saw
        # (`seen`) is kept for the calibration, which learns where it puts a pupil looking ahead. A blink there
        # is still read (the image's shut-eye cue)
        collecting = self.observations is not None
        if landmarks is None:
            if detected is None:
                gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY) if gray is None else gray
                found = self.detection(gray, timings, frame.timestamp_ns)
            else:
                found, found_timings = detected
                timings.update(found_timings)
                start -= 1e-3 * sum(found_timings.values())  # its time (in another process) counts in the total
            if found is None:
                return self._lost(frame, timings, start, stale)
            points, spread, pupils, scores = found
            seen = pupils
            if collecting and pupils is not None:  # the gaze held (no pupil shows), the image's word on shut eyes
                pupils = (pupils[0], np.zeros_like(pupils[1]), pupils[2])  # heard: a blink in the first second
        else:
            points = np.asarray(landmarks, dtype=np.float64)
            points = np.vstack([np.full((17, 2), np.nan), points]) if len(points) == 51 else points
        t = time.perf_counter()
        seconds = frame.timestamp_ns * 1e-9
        held = self._held_gaze(seconds)
        heard = None if scores is None else model_scores(scores, self._scored)
        fit = self.fitter.fit(points[17:], frame.depth, frame.intrinsics, self.rotation, self.translation,
                              self.weights, spread=spread, pupils=pupils, held=held, scores=heard)
        timings["fit"] = 1000 * (time.perf_counter() - t)
        worst = max(self.options.max_residual_px,
                    self.options.max_residual_span * float(np.linalg.norm(points[45] - points[36])))
        if fit.residual_px > worst and self.rotation is not None:
            # the warm start led astray (a sudden turn): fit again from the landmarks alone
            fit = self.fitter.fit(points[17:], frame.depth, frame.intrinsics, None, None, np.zeros(self.model.n_shapes),
                                  spread=spread, pupils=pupils, held=held, scores=heard)
        if fit.residual_px > worst:
            return self._lost(frame, timings, start, stale)
        if not stale:
            self._saw_pupils(pupils, fit.weights, seconds)
            t = time.perf_counter()
            self._calibrate(frame, fit, points[17:], seen)
            if collecting:  # the neutral frames' collection and, at its end, making the user's model
                timings["calibrate"] = 1000 * (time.perf_counter() - t)
        t = time.perf_counter()
        if stale:
            weights, rotation, translation = fit.weights, fit.rotation, fit.translation
        else:
            self.rotation, self.translation, self.weights = fit.rotation, fit.translation, fit.weights
            self.detection.box.follow(frame.intrinsics.project(self.fitter.l0 @ fit.rotation.T + fit.translation))
            weights = np.clip(self.f_weights(fit.weights, seconds), 0, 1)
            pose = self.f_pose(np.r_[cv2.Rodrigues(fit.rotation)[0].ravel(), fit.translation], seconds)
            rotation, translation = cv2.Rodrigues(pose[:3])[0], pose[3:]
        timings["filter"] = 1000 * (time.perf_counter() - t)
        return self._record(frame, "tracked", rotation, translation, weights, points, timings, start, stale,
                            None if pupils is None or collecting else pupils[0])

    def track_all(self, frames) -> Iterator[dict]:
        """Each frame's record, in order (as `TrackerProcess.track_all`, which works on two at once)."""
        for frame in frames:
            yield self.track(frame)

    @property
    def face2d(self) -> np.ndarray | None:
        """The neutral landmarks `(51,2)` under the last fitted pose, in the image, while tracking; else None."""
        return self.detection.box.face2d

    def _saw_pupils(self, pupils, weights: np.ndarray, seconds: float) -> None:
        """Keep each eye's gaze where its pupil showed whole (`SEEN_WHOLE`)."""
        if pupils is None:
            return
        for e in (0, 1):
            if pupils[1][e] >= SEEN_WHOLE:
                eye = self._look_eye == e
                self.open_gaze[eye], self.open_at[e] = weights[eye], seconds

    def _held_gaze(self, seconds: float) -> np.ndarray:
        """The weights whose eyeLook entries a hidden pupil's eye holds: the last frame's, but for an eye whose
        pupil showed whole less than `blink_hold_s` ago, the gaze it had then."""
        held = self.weights.copy()
        for e in (0, 1):
            if seconds - self.open_at[e] <= self.options.blink_hold_s:
                eye = self._look_eye == e
                held[eye] = self.open_gaze[eye]
        return held

    def _lost(self, frame, timings, start, stale):
        if not stale:
            self.detection.box.follow(None)
            self.weights = self.weights * self.options.lost_decay
            self.f_weights.reset()
            self.f_pose.reset()
            self.rotation = self.translation = None
        rotation = np.eye(3) if self.last is None else np.array(self.last["pose"]["R"])
        translation = np.zeros(3) if self.last is None else np.array(self.last["pose"]["t"])
        return self._record(frame, "lost", rotation, translation, self.weights, None, timings, start, stale)

    def _record(self, frame, status, rotation, translation, weights, points, timings, start, stale, pupils=None):
        timings["total"] = 1000 * (time.perf_counter() - start)
        record = {
            "frame": frame.index, "timestamp_ns": frame.timestamp_ns, "status": status,
            "pose": {"R": np.asarray(rotation).tolist(), "t": np.asarray(translation).tolist()},
            "weights": {n: float(v) for n, v in zip(self.model.names, weights)},
            "landmarks2d": None if points is None else [None if not np.isfinite(p).all() else [float(p[0]), float(p[1])]
                                                         for p in points],
            "timings_ms": {k: round(v, 3) for k, v in timings.items()},
            "calibration": "off" if self.calibration is None else
                           "calibrated" if self.calibrated is not None else "calibrating",
        }
        if self.eyes is not None:  # each eye's gaze in the head's (the model's) frame, +z ahead
            record["gaze"] = dict(zip(("left", "right"), np.round(self.eyes.directions(weights), 5).tolist()))
        if pupils is not None:
            record["pupils2d"] = np.round(pupils, 2).tolist()
        if not stale:
            self.last = record
        return record
