"""Facial landmarks on colour images: dlib's HOG face detector and 68-point shape predictor.

`LandmarkDetector` is the one small interface (`find`, `landmarks`); `Dlib68` implements it. The tracker detects
only when the face is lost; otherwise it predicts from the previous frame's landmarks, and the shape predictor
alone costs about a millisecond.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .models import shape_predictor_68


class LandmarkDetector(Protocol):
    def find(self, gray: np.ndarray) -> tuple[tuple[int, int, int, int], float] | None:
        """The most confident face box (left, top, right, bottom) and its score, or None."""

    def landmarks(self, gray: np.ndarray, box) -> np.ndarray:
        """68 points `(68,2)` in pixels inside `box`."""


class Dlib68:
    """dlib HOG detector + 68-point predictor. Detections scoring under `min_score` are false faces."""

    def __init__(self, min_score: float = 0.0, upsample: int = 0):
        import dlib

        self._dlib = dlib
        self._detector = dlib.get_frontal_face_detector()
        self._predictor = dlib.shape_predictor(str(shape_predictor_68()))
        self.min_score, self.upsample = min_score, upsample

    def find(self, gray: np.ndarray):
        rects, scores, _ = self._detector.run(np.ascontiguousarray(gray), self.upsample, self.min_score)
        if not len(rects):
            return None
        best = int(np.argmax(scores))
        r = rects[best]
        return (r.left(), r.top(), r.right(), r.bottom()), float(scores[best])

    def landmarks(self, gray: np.ndarray, box) -> np.ndarray:
        rect = self._dlib.rectangle(*(int(round(v)) for v in box))
        shape = self._predictor(np.ascontiguousarray(gray), rect)
        return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)


def box_of(points: np.ndarray, grow: float = 0.1) -> tuple[float, float, float, float]:
    """A face box around landmarks, the way dlib's detector frames a face (a little wider than the points)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = grow * (hi - lo)
    return (lo[0] - pad[0], lo[1] - pad[1], hi[0] + pad[0], hi[1] + pad[1])
