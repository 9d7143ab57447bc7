"""Facial landmarks on colour images: dlib's HOG face detector and 68-point shape predictor.

`LandmarkDetector` is the one small interface (`find`, `find_near`, `landmarks_with_spread`); `Dlib68` implements
it. The tracker runs the detector over the whole frame only when the face is lost; while tracking, the predictor
starts from a box carried by the fitted head pose, and `find_near` (the region around the face only) confirms now
and then that the face is still there.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .models import shape_predictor_68


class LandmarkDetector(Protocol):
    def find(self, gray: np.ndarray) -> tuple[tuple[int, int, int, int], float] | None:
        """The nearest face's box (left, top, right, bottom: the biggest of those found) and its score, or None."""

    def find_near(self, gray: np.ndarray, box) -> tuple[tuple[int, int, int, int], float] | None:
        """Like `find`, but only around a box where the face was (cheap; confirms the face is still there)."""

    def landmarks_with_spread(self, gray: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
        """68 points `(68,2)` in pixels inside `box`, and how sure of each it is: `(68,)` pixels, 0 for sure
        (the fitter weighs each point by its spread added to the usual noise)."""


# Framings of the face box the predictor is run on, as (scale, shift x, shift y) of the box (shifts in box widths).
# Its answer moves by pixels with the box, and not the same way at every point: the mean over a few framings of
# the same face is steadier, and how far apart they put a point is the predictor's doubt about it there. Ad hoc,
# on a synthetic sequence: the eye openings it measured correlated with the true ones at 0.75 from one box, 0.81
# from these three, 0.85 from five scales and 0.89 from nine framings; each costs one more predictor run (about
# 2 ms in the tracker), and three keep detector + fit inside 12 ms.
FRAMINGS = ((1.0, 0.0, 0.0), (0.9, 0.0, 0.0), (1.1, 0.0, 0.0))


class FaceFinder:
    """dlib's HOG face detector alone (no model file to load): where the faces are. Detections scoring under
    `min_score` are false faces."""

    def __init__(self, min_score: float = 0.0, upsample: int = 0):
        import dlib

        self._dlib = dlib
        self._detector = dlib.get_frontal_face_detector()
        self.min_score, self.upsample = min_score, upsample

    def find(self, gray: np.ndarray):
        rects, scores, _ = self._detector.run(np.ascontiguousarray(gray), self.upsample, self.min_score)
        if not len(rects):
            return None
        # the nearest face, not the surest: a second person behind the user (or a face on a poster) can score higher
        best = int(np.argmax([r.width() * r.height() for r in rects]))
        r = rects[best]
        return (r.left(), r.top(), r.right(), r.bottom()), float(scores[best])

    def find_near(self, gray: np.ndarray, box, face_px: int = 80):
        """The detector run only on the region around `box`, scaled so the face is ~`face_px` wide (dlib's
        smallest face is 80 px): a few milliseconds instead of tens for the whole frame."""
        import cv2

        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        left, top = int(max(x0 - 0.5 * w, 0)), int(max(y0 - 0.5 * h, 0))
        right, bottom = int(min(x1 + 0.5 * w, gray.shape[1])), int(min(y1 + 0.5 * h, gray.shape[0]))
        if right - left < 8 or bottom - top < 8:
            return None
        scale = min(1.0, 1.25 * face_px / max(w, 1.0))
        crop = cv2.resize(gray[top:bottom, left:right], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        found = self.find(crop)
        if found is None:
            return None
        (a, b, c, d), score = found
        return (a / scale + left, b / scale + top, c / scale + left, d / scale + top), score


class Dlib68(FaceFinder):
    """dlib HOG detector + 68-point predictor. The landmarks are the mean of the predictor's over `framings` of
    the box, their spread the RMS distance of the framings' answers from it."""

    def __init__(self, min_score: float = 0.0, upsample: int = 0, framings=FRAMINGS):
        super().__init__(min_score, upsample)
        self._predictor = self._dlib.shape_predictor(str(shape_predictor_68()))
        self.framings = np.asarray(framings, dtype=np.float64).reshape(-1, 3)

    def landmarks_with_spread(self, gray: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
        gray = np.ascontiguousarray(gray)
        x0, y0, x1, y1 = box
        centre, half = np.array([x0 + x1, y0 + y1]) / 2, np.array([x1 - x0, y1 - y0]) / 2
        answers = np.zeros((len(self.framings), 68, 2))
        for i, (scale, dx, dy) in enumerate(self.framings):
            c = centre + 2 * half * (dx, dy)
            rect = self._dlib.rectangle(*(int(round(v)) for v in np.r_[c - scale * half, c + scale * half]))
            answers[i] = [[p.x, p.y] for p in self._predictor(gray, rect).parts()]
        points = answers.mean(axis=0)
        return points, np.sqrt(((answers - points) ** 2).sum(axis=2).mean(axis=0))

    def landmarks(self, gray: np.ndarray, box) -> np.ndarray:
        """The 68 points `(68,2)` alone."""
        return self.landmarks_with_spread(gray, box)[0]

