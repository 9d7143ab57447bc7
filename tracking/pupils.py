"""Pupils in the image: where each eye's pupil is, found in a crop framed by the eye's corners.

`PupilFinder` is the interface (`find(gray, points68)` -> pupils `(2,2)` in pixels and how much each shows `(2,)`
in [0, 1], eyes in the order left, right of the subject). How much a pupil shows is the same measure for both:
how much darker than the eye's opening a disc the iris's size is there (a shut lid is skin, no darker where the
iris would be), times how much of a pupil-sized disc where the pupil was found lies inside the eye's contour (a
lid closing over it). The contrast alone took the lashes of a shut eye, dark and inside its thin contour, for a
pupil that showed whole, low in the eye: a blink read as a look down (with the true landmarks, eyeBlink 0.42 and
eyeLookDown 0.67 where the truth was 1.0 and 0.09). The eye's aspect ratio from its contour points was tried first
and read a look down (the lid follows the eye) as the eye half shut; the pupil's disc inside the contour does not,
since the pupil moves down with the lid. The network's confidence does not tell a shut eye from an open one.
Two implement it:

- `GazeNet`: OpenSeeFace's pupil network (`mnv3_gaze32_split_opt.onnx`, BSD-2-Clause, trained on real eyes),
  run with onnxruntime on both eyes in one call;
- `DarkestDisc`: the classical answer, the place inside the eye's contour where a disc the size of the iris is
  darkest, then the darkest spot near it, the pupil itself.

On our frames with dlib's points (ad hoc, 120 frames, open eyes): `DarkestDisc` 0.03 eye widths median error
(under a pixel), 0.6 ms for both eyes; the network 0.09 on colour crops, 0.14 on grey ones, 1.9 ms. The tracker
uses `DarkestDisc` unless told (`--pupils net`): the network was trained on real eyes, which these are not.

Both use the same crop (OpenSeeFace's): the image turned about the outer corner so the corners are level, a box
centred between them 2.8 corner half-distances wide and 2.4 high, the subject's left eye mirrored so both look
alike.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from rgbd_retarget.keyshapes.errors import InputError

# dlib's eye points: the subject's left eye is 42-47 (on the image's right), outer corner first
EYES = {"left": (45, 42, range(42, 48)), "right": (36, 39, range(36, 42))}
CROP = 32
MEAN, STD = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
SHOWN_CONTRAST = 0.12  # an iris disc this much darker than the opening's median (or more) shows wholly
PUPIL = 0.07  # the pupil's radius in corner distances (4 mm in a 30 mm eye)
# a pupil with less than this much of its disc inside the eye's contour is hidden, with this much or more it shows
# wholly (ad hoc, true landmarks: below 0.4 the found pupil was off by 0.11-0.16 eye widths, above 0.6 by 0.02)
UNCOVERED = (0.3, 0.6)
SEEN_WHOLE = 0.95  # a pupil that shows this much (`PupilFinder.find`) is seen whole
SCLERA = (-0.1, 0.0)  # an eye's opening this much darker than the skin around (relative) is shut; as bright, open
_DISC = np.array([(x, y) for x in np.linspace(-1, 1, 9) for y in np.linspace(-1, 1, 9) if x * x + y * y <= 1])


class PupilFinder(Protocol):
    def find(self, gray: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pupils `(2,2)` in image pixels (left eye, right eye) and how much each shows `(2,)` in [0, 1]."""


class _Opening:
    """One eye's crop with its opening (the contour filled), and the iris-sized disc's mean brightness."""

    def __init__(self, piece: np.ndarray, frame: np.ndarray, contour: np.ndarray):
        self.piece = piece.astype(np.float32)
        self.inside = np.zeros((CROP, CROP), np.uint8)
        self.contour = (contour @ frame[:, :2].T + frame[:, 2]).astype(np.float32)
        cv2.fillPoly(self.inside, [np.round(8 * self.contour).astype(np.int32)], 1, shift=3)
        self.radius = int(round(0.45 * CROP / (2 * 1.4)))  # an iris is about 0.45 of the corners' half-distance
        self.level = float(np.median(self.piece[self.inside > 0])) if self.inside.any() else 0.0

    @cached_property
    def mean(self) -> np.ndarray:
        """The crop's mean brightness over an iris-sized disc at each pixel (made when a pupil is looked for)."""
        disc = np.zeros((2 * self.radius + 1,) * 2, np.float32)
        cv2.circle(disc, (self.radius, self.radius), self.radius, 1.0, -1)
        return cv2.filter2D(self.piece, -1, disc / disc.sum(), borderType=cv2.BORDER_REPLICATE)

    def brightness(self) -> float:
        """The opening's brightest (95th percentile) over the skin above and below the eye (the crop's top and
        bottom four rows), relative: an open eye's white shows over the skin; NaN where there is no opening."""
        inside = self.piece[self.inside > 0]
        if not inside.size:
            return float("nan")
        skin = max(float(np.median(np.r_[self.piece[:4].ravel(), self.piece[-4:].ravel()])), 1.0)
        return float((np.percentile(inside, 95) - skin) / skin)

    def shown(self, at: np.ndarray, pupil: np.ndarray | None = None) -> float:
        """How much a pupil shows, in [0, 1]: the iris's disc at crop pixel `at` darker than the opening, and the
        pupil's own disc at `pupil` (default `at`) inside the contour."""
        x, y = np.clip(np.round(at).astype(int), 0, CROP - 1)
        if not self.inside.any():
            return 0.0
        dark = np.clip((self.level - self.mean[y, x]) / max(self.level, 1.0) / SHOWN_CONTRAST, 0, 1)
        return float(dark * np.clip((self.uncovered(at if pupil is None else pupil) - UNCOVERED[0])
                                    / (UNCOVERED[1] - UNCOVERED[0]), 0, 1))

    def uncovered(self, pupil: np.ndarray) -> float:
        """The fraction of a pupil-sized disc at crop pixel `pupil` that lies inside the eye's contour."""
        # the crop is 2.8 corner half-distances wide and 2.4 high: a round pupil is an ellipse in it
        points = pupil + _DISC * PUPIL * CROP / np.array([1.4, 1.2])
        return float(_inside(self.contour, points).mean())


def _inside(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Which of `points (p,2)` lie inside `polygon (c,2)` (even-odd rule: rightward rays crossing its edges)."""
    x, y = points[:, :1], points[:, 1:]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    spans = (y0 > y) != (y1 > y)  # the edge spans the ray's height (never for a level edge)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = x0 + (x1 - x0) * (y - y0) / (y1 - y0)
    return (spans & (x < at)).sum(axis=1) % 2 == 1


def _openings(pieces: np.ndarray, frames: list, points: np.ndarray) -> list:
    """Both eyes' crops (grey or colour, from `crops`) as `_Opening`s."""
    if pieces.ndim == 4:
        pieces = [cv2.cvtColor(p, cv2.COLOR_RGB2GRAY) for p in pieces]
    return [_Opening(p, f, points[list(c)]) for p, f, (_, _, c) in zip(pieces, frames, EYES.values())]


def openings(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each eye's (left, right) opening brightness `(2,)` (`_Opening.brightness`) from the image and the 68
    points `(68,2)`."""
    return np.array([eye.brightness() for eye in _openings(*crops(image, points), points)])


def shut(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """How surely each eye (left, right) is shut, in [0, 1], from the image and the 68 points `(68,2)`.

    An open eye shows its white inside its contour, brighter than the skin above and below the eye; a shut one
    shows lid and lashes there, no brighter. On webcam-like frames dlib's lid points stay apart on a shut eye
    (the template, performance 5: the fit's eyeBlink 0.04-0.34 in the six frames where the truth's eyes were
    shut); this reads it from the pixels: the opening's brightest (95th percentile) over the skin, relative,
    at or below `SCLERA[0]` is shut, at or above `SCLERA[1]` open (against a person's own levels: `ShutCue`). Ad hoc,
    three webcam-like performances (the template's 5 and 13, identity 0's 9): 23 of the 30 eye-frames where the
    truth's eye was shut read 0.83 or more (the rest where dlib's points had left the eye, or a side-lit eye half
    way); 3 of 1,382 open ones read over 0.2 (a side-lit eye, whose skin was nearly as bright as its white).
    """
    return _shut(openings(image, points), np.tile(np.asarray(SCLERA, float), (2, 1)))


def _shut(bright: np.ndarray, sclera: np.ndarray) -> np.ndarray:
    """`(2,)` in [0, 1] from each eye's opening brightness against its (shut, open) levels `sclera (2,2)`."""
    out = np.clip((sclera[:, 1] - bright) / (sclera[:, 1] - sclera[:, 0]), 0, 1)
    return np.where(np.isnan(bright), 0.0, out)


class ShutCue:
    """`shut` against each eye's own open level, learnt over the session: a real person's white can show no
    brighter than the skin around it (a small, shadowed or low-resolution eye: the 400x300 webcam clip's open
    eyes read -0.11 and -0.25, under `SCLERA`'s shut level, and the fit held them shut, eyeBlink 0.9 in 96 % of
    its frames). An eye is open most of the time, so the median brightness of its last `window` frames (once
    `settle` have come) is open; `margin` under it is where "open" starts, and `SCLERA`'s span under that shut.
    An eye whose median stands `margin` over `SCLERA`'s open level keeps `SCLERA` (the synthetic performer's
    did: 0.10-1.9)."""

    def __init__(self, window: int = 300, settle: int = 15, margin: float = 0.05):
        from collections import deque

        self.seen = deque(maxlen=window)
        self.settle, self.margin = settle, margin

    def __call__(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """How surely each eye is shut `(2,)`; nothing (zeros) until `settle` frames have shown its open level:
        a dark eye read against `SCLERA` would read shut."""
        bright = openings(image, points)
        self.seen.append(bright)
        return _shut(bright, self.levels()) if len(self.seen) >= self.settle else np.zeros(2)

    def levels(self) -> np.ndarray:
        """Each eye's (shut, open) brightness levels `(2,2)` from the frames seen."""
        with np.errstate(all="ignore"):
            median = np.nanmedian(np.array(self.seen), axis=0)
        opened = np.where(np.isnan(median), SCLERA[1], np.minimum(SCLERA[1], median - self.margin))
        return np.stack([opened - (SCLERA[1] - SCLERA[0]), opened], axis=1)


def pupil_finder(spec) -> "PupilFinder | None":
    """The finder a spec names: None (no gaze), "disc" (`DarkestDisc`) or the path of the network's .onnx file
    (`GazeNet`). A spec, not a finder, is what crosses to a tracker's process (an onnxruntime session does not)."""
    if spec is None or not isinstance(spec, (str, Path)):
        return spec
    if spec == "disc":
        return DarkestDisc()
    path = Path(spec)
    if path.suffix != ".onnx" or not path.is_file():
        raise InputError(f"{spec}: pupils are found by 'disc' or by a pupil network's .onnx file, and this is neither")
    return GazeNet(path)


def crop_frames(points: np.ndarray) -> list[np.ndarray]:
    """Per eye (left, right), the affine map `(2,3)` from the image to its `CROP`x`CROP` crop, mirrored for the
    left eye, from the 68 points `(68,2)`."""
    out = []
    for side, (outer, inner, _) in EYES.items():
        a, b = points[outer], points[inner]
        if side == "left":  # mirrored: its outer corner on the crop's left, as the right eye's is
            a, b = b, a
        centre = (a + b) / 2
        half = np.linalg.norm(b - a) / 2
        angle = np.arctan2(*(b - a)[::-1])
        c, s = np.cos(angle), np.sin(angle)
        sx, sy = CROP / (2 * 1.4 * half), CROP / (2 * 1.2 * half)
        # crop = S · Rᵀ · (x - centre) + CROP/2, then x mirrored for the left eye
        m = np.array([[sx * c, sx * s], [-sy * s, sy * c]])
        if side == "left":
            m[0] *= -1
        out.append(np.c_[m, CROP / 2 - m @ centre])
    return out


def to_image(frame: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Crop pixels `(2,)` back into the image through the inverse of the crop's affine `frame` `(2,3)`."""
    return np.linalg.solve(frame[:, :2], xy - frame[:, 2])


def crops(image: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Both eyes' crops `(2, CROP, CROP[, c])` from a grey or colour image, and their affine maps."""
    frames = crop_frames(points)
    out = np.stack([cv2.warpAffine(image, f, (CROP, CROP), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                    for f in frames])
    return out, frames


class GazeNet:
    """OpenSeeFace's pupil network (the models folder's README holds its contract, checked here on rendered
    eyes: the decoded pupils land near the drawn ones). It was trained on colour crops; in a session it gets
    grey ones (the tracker process is sent the grey image only), which cost it accuracy on our frames. Its
    second output, `blink`, does not follow the lids: over three performances (ad hoc) its two values
    correlated with the true eyeBlink at |r| <= 0.30 on crops from the true points, <= 0.11 from dlib's."""

    def __init__(self, path):
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # one eye pair is a few milliseconds; threads would fight the renderer
        options.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def find(self, gray: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pieces, frames = crops(gray, points)
        openings = _openings(pieces, frames, points)
        rgb = np.repeat(pieces[..., None], 3, axis=3) if pieces.ndim == 3 else pieces
        x = ((rgb / 255.0 - MEAN) / STD).astype(np.float32).transpose(0, 3, 2, 1)  # (eye, channel, x, y)
        out = self.session.run(["output"], {"input": np.ascontiguousarray(x)})[0]  # (2, 3, 8, 8)
        pupils, shown = np.zeros((2, 2)), np.zeros(2)
        for e in range(2):
            cell = int(np.argmax(out[e, 0]))
            i, j = divmod(cell, 8)  # the map's first index is x
            p = np.clip(out[e, 1:, i, j], 1e-6, 1 - 1e-6)
            offset = CROP * np.log(p / (1 - p)) / 8
            at = np.array([CROP * i / 8, CROP * j / 8]) + offset
            pupils[e] = to_image(frames[e], at)
            shown[e] = openings[e].shown(at)
        return pupils, shown


class DarkestDisc:
    """Where a disc the size of the iris centred inside the eye's contour is darkest, refined to the centroid of
    what is darker than the opening's median in the disc and inside the contour, then the darkest 3x3 spot within
    0.8 iris radii of that: the pupil. The iris's disc alone sinks when a lid covers its top (on a performance
    that looks up, 0.082 eye widths median error; with the pupil step 0.029). Letting the disc's centre reach
    beyond the contour, or scoring only the disc's part inside it, found the lashes and lids instead (3-5x the
    median error)."""

    def find(self, gray: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pieces, frames = crops(gray, points)
        openings = _openings(pieces, frames, points)
        pupils, shown = np.zeros((2, 2)), np.zeros(2)
        yy, xx = np.mgrid[0:CROP, 0:CROP]
        for e, (eye, frame) in enumerate(zip(openings, frames)):
            if eye.inside.sum() < 4:
                continue
            mean = np.where(eye.inside > 0, eye.mean, np.inf)
            y, x = np.unravel_index(int(np.argmin(mean)), mean.shape)
            near = ((xx - x) ** 2 + (yy - y) ** 2 <= eye.radius**2) & (eye.inside > 0)
            dark = np.clip(eye.level - eye.piece, 0, None) * near
            at = np.array([x, y], dtype=np.float64)
            if dark.sum() > 0:
                at = np.array([(dark * xx).sum(), (dark * yy).sum()]) / dark.sum()
            # the pupil itself, darker still, where the iris's disc is partly under a lid
            small = cv2.blur(eye.piece, (3, 3))
            near_iris = ((xx - at[0]) ** 2 + (yy - at[1]) ** 2 <= (0.8 * eye.radius) ** 2) & (eye.inside > 0)
            if near_iris.any():
                py, px = np.unravel_index(int(np.argmin(np.where(near_iris, small, np.inf))), small.shape)
                at = np.array([px, py], dtype=np.float64)
            pupils[e] = to_image(frame, at)
            shown[e] = eye.shown(np.array([x, y]), at)
        return pupils, shown
