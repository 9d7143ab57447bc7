"""MediaPipe's Face Landmarker (Google, Apache-2.0) as the landmark source: 478 points a frame (the irises
among them) and ARKit's 52 blendshape scores, from one network run on the CPU.

The fitter reads the source model's 51 landmarks (dlib 17-67, `keyshapes.landmarks`), so each is carried into
MediaPipe's mesh once (`face_mesh_51.json`, made by `face_mesh_correspondence.py` from the synthetic performer,
whose true landmarks are known): a fixed convex combination of a few of the 478. The points come out where the
model's own landmarks are, on the model's own definition of a lid or a lip line, which dlib's are not (hence
dlib's calibration offsets). The scores, read against each person's own range (`ScoreLevels`), say how shut
each eye is and what the brows and lips do, where the points see little. The pupils are found in the image
between the mapped eye points, as with dlib's (`pupils.py`): MediaPipe's own iris centres read the synthetic
performer's gaze 10-12° off (the disc finder between its points: 3.2-3.4°; ad hoc, performances 5 and 9).

It runs in VIDEO mode: after the first frame it follows the face from the last one's points instead of
detecting it again (4 ms a frame at 400x300 here, the detector's run included when the face is lost).
"""

from __future__ import annotations

import json
import weakref
from contextlib import contextmanager, nullcontext
from pathlib import Path

import cv2
import numpy as np

from rgbd_retarget.keyshapes.arkit import ARKIT_52, MERGED, ict_name
from rgbd_retarget.keyshapes.errors import InputError

CORRESPONDENCE = Path(__file__).with_name("face_mesh_51.json")
# each eye's eyeBlink score, eyes in the fitter's order (the subject's left, the image's right, first)
BLINKS = (ARKIT_52.index("eyeBlinkLeft"), ARKIT_52.index("eyeBlinkRight"))
# the raw score that reads 1: MediaPipe's blinks peak at 0.7-0.75 on real faces (the others reach 0.9 and more)
TOPS = {"eyeBlinkLeft": 0.65, "eyeBlinkRight": 0.65}
SCORE_TOPS = np.array([TOPS.get(n, 1.0) for n in ARKIT_52])
# The smallest span a score's own range may have (below, a face that has not made the shape yet would read its
# noise as the shape); the brows' and the blinks' are learnt. MediaPipe reads lp_d3's raised brows 0.18 against
# 0.04 at rest, 0.06 against the top, 0.59 against her own range (ad hoc, one run each: a floor of 0.15 0.63, of
# 0.25 0.49; on the synthetic performer, whose brows never pass 0.56, r(browOuterUp) 0.77-0.89 against 0.83-0.93
# unlearnt, the MAE 0.051-0.058 against 0.042-0.051). Her winks peak at 0.51 and 0.38 raw: against her own range
# (at least 0.4) they read 0.74 / 0.58 where against the fixed top they read 0.64 / 0.50, single_face's shut eyes
# 0.92 against 0.85; at a floor of 0.3 lp_d10's made-up open eyes, looking aside, read over 0.5 in 9 % of their
# frames (bench_real, ad hoc; learnt so before the blink scores were taken only where the pupil is hidden,
# `Detection`, the blinks of the clip with most shut frames peaked lower: WolfgangLanger 0.94 -> 0.75)
FLOORS = {"browInnerUp": 0.2, "browOuterUpLeft": 0.2, "browOuterUpRight": 0.2, "eyeBlinkLeft": 0.4,
          "eyeBlinkRight": 0.4}
SCORE_FLOORS = np.array([FLOORS.get(n, np.inf) for n in ARKIT_52])


def correspondence(path: Path = CORRESPONDENCE) -> np.ndarray:
    """The map `(51,478)` from MediaPipe's points to the model's 51 landmarks (rows sum to 1)."""
    data = json.loads(Path(path).read_text())
    m = np.zeros((51, 478))
    for row, (idx, w) in enumerate(data["landmarks"]):
        m[row, idx] = w
    return m


@contextmanager
def quiet():
    """Standard error closed at the descriptor: MediaPipe's native code logs a dozen INFO lines as it sets up
    and tears down, through no switch the Python side can reach."""
    import os
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _close(landmarker) -> None:
    with quiet():
        landmarker.close()


class FaceMesh:
    """The Face Landmarker over a frame at a time (`observe`), following the faces from frame to frame: up to
    `faces` of them, the nearest (biggest) given. One: the landmarker's detector took the nearer of two faces in
    `tests/test_tracker.py`, and with two asked for a one-face clip read otherwise and slower (ad hoc, one run:
    cap12's blinks 0.90 -> 0.83, 7.1 -> 8.2 ms a frame; why, not looked into)."""

    def __init__(self, model_path, faces: int = 1):
        from mediapipe.tasks.python import BaseOptions, vision

        path = Path(model_path)
        if not path.is_file():
            raise InputError(f"{path}: no MediaPipe face landmarker model; run 'retarget data fetch' "
                             "(or use --landmarks dlib)")
        options = vision.FaceLandmarkerOptions(
            base_options=BaseOptions(model_asset_path=str(path)), running_mode=vision.RunningMode.VIDEO,
            num_faces=faces, output_face_blendshapes=True)
        with quiet():
            self._landmarker = vision.FaceLandmarker.create_from_options(options)
        # closed before the interpreter tears its modules down (the landmarker's own __del__ then fails)
        self.close = weakref.finalize(self, _close, self._landmarker)
        self._last_ms = -1
        # None only while `face_mesh_correspondence` makes the file, from this class's points
        self.map51 = correspondence() if CORRESPONDENCE.is_file() else None

    def observe(self, image: np.ndarray, timestamp_ns: int, keep=None):
        """(points `(478,2)` pixels, scores `{ARKit name: score}`) of the biggest face in `image` (RGB or grey
        `(h,w[,3])` uint8), or None. Timestamps must grow: a frame no later than the last is given the next
        millisecond (the landmarker's own smoothing keys on them). `keep` `(left, top, right, bottom)`: only that
        part of the image is shown, the rest grey (the frame's size kept: the landmarker follows a face from
        one frame's place in it to the next)."""
        import mediapipe as mp

        if keep is not None:
            h, w = image.shape[:2]
            x0, y0 = (max(int(v), 0) for v in keep[:2])
            x1, y1 = min(int(np.ceil(keep[2])), w), min(int(np.ceil(keep[3])), h)
            shown = np.full_like(image, 128)
            shown[y0:y1, x0:x1] = image[y0:y1, x0:x1]
            image = shown
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        ms = max(int(timestamp_ns // 1_000_000), self._last_ms + 1)
        frame = mp.Image(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(image))
        with quiet() if self._last_ms < 0 else nullcontext():  # the first run logs its set-up
            result = self._landmarker.detect_for_video(frame, ms)
        self._last_ms = ms
        if not result.face_landmarks:
            return None
        h, w = image.shape[:2]
        meshes = [np.array([[p.x * w, p.y * h] for p in face]) for face in result.face_landmarks]
        best = int(np.argmax([np.prod(np.ptp(m, axis=0)) for m in meshes]))
        scores = {c.category_name: c.score for c in result.face_blendshapes[best]}
        return meshes[best], scores


def arkit_columns(names) -> np.ndarray:
    """For each of the model's shape `names`, the index of its ARKit score in `ARKIT_52` `(len(names),)`, -1 where
    it has none (a merged ARKit shape gives both its ICT halves its score)."""
    by_ict = {name: k for k, arkit in enumerate(ARKIT_52) for name in MERGED.get(arkit, (ict_name(arkit),))}
    return np.array([by_ict.get(n, -1) for n in names])


def model_scores(scores, columns: np.ndarray) -> np.ndarray:
    """Scores in `ARKIT_52`'s order `(52,)` (or a dict by ARKit name) as the model's weights, by `arkit_columns`;
    NaN for a shape with no score."""
    if isinstance(scores, dict):
        scores = np.array([scores.get(n, np.nan) for n in ARKIT_52])
    return np.where(columns >= 0, np.asarray(scores, dtype=np.float64)[columns], np.nan)


class ScoreLevels:
    """Each score against the person's own range, learnt over the session: the `rest` percentile of a score
    over the last `window` frames is where this face rests, its `high` percentile how far this face goes, and
    the span between them is 0 to 1, held between `floor` (a face that has not yet made the shape: its noise
    must not read as the shape) and the span from rest to `top` (the raw score that reads 1 on anyone); an
    infinite floor keeps the span at the latter, unlearnt. Until `settle` frames have come the first stands for
    those not yet seen: the rest is that frame's until others say otherwise (a wink in the first half second
    reads; with nothing said until then lp_d3's first wink read 0.29, now 0.61; a rest of 0 instead read the
    template's half-shut eyes into cap12's first frames, 0.62).

    A face rests most of the time, but not at every shape: the median put a webcam smile held for two thirds
    of its clip at rest (0.88 read 0.57); the 25th percentile keeps it, and still takes a rest that MediaPipe
    reads high for this face (lp_d10's arched brows: browInnerUp 0.85 at rest) as rest. The 10th read open eyes
    higher (cap12 0.11 against 0.06)."""

    def __init__(self, top: np.ndarray, floor: np.ndarray, window: int = 900, settle: int = 15,
                 rest: float = 25.0, high: float = 99.0):
        self.top, self.floor = np.asarray(top, dtype=np.float64), np.asarray(floor, dtype=np.float64)
        self.seen = np.zeros((window, len(self.top)))  # a ring: the last `window` frames' scores, in any order
        self.count = 0
        self.settle, self.rest, self.high = settle, rest, high

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        if self.count == 0:  # until `settle` have come the first frame stands for the rest not yet seen
            self.seen[: self.settle] = raw
        self.seen[self.count % len(self.seen)] = raw
        self.count += 1
        seen = self.seen[: max(min(self.count, len(self.seen)), self.settle)]
        rest, high = np.percentile(seen, [self.rest, self.high], axis=0)
        most = np.maximum(self.top - rest, 0.05)
        span = np.clip(high - rest, np.minimum(self.floor, most), most)
        return np.clip((raw - rest) / span, 0.0, 1.0)
