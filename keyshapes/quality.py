"""Quality figures of a rig's key shapes: displacement, flipped triangles, drift far from the face, and the
semantic checks (do the eyes close, does the jaw open as far as the avatar's mouth allows)."""

from __future__ import annotations

import numpy as np

from .landmarks import dlib
from .model import BlendshapeModel

# (upper, lower) eyelid landmark pairs per eye, dlib numbering; _L is the subject's left eye (dlib 42-47).
EYELIDS = {"L": [(43, 47), (44, 46)], "R": [(37, 41), (38, 40)]}


def mouth_opening(points: np.ndarray) -> float:
    """Inner-lip gap (dlib 62 to 66)."""
    return float(np.linalg.norm(points[dlib(62)] - points[dlib(66)]))


def mouth_size(points: np.ndarray) -> float:
    """Nose bottom to lower-lip centre (dlib 33 to 57): the mouth's vertical scale (eq. 18's mouth case)."""
    return float(np.linalg.norm(points[dlib(33)] - points[dlib(57)]))


def blink_ratio(model: BlendshapeModel, shape: str, side: str) -> float:
    """Signed eyelid gap in `shape` over the neutral's, measured along each neutral lower-to-upper direction:
    1 is unchanged, 0 fully closed, negative an upper lid pushed through the lower one."""
    rest, moved = model.landmark_positions(), model.landmark_positions(model.shape(shape))
    ratios = []
    for upper, lower in EYELIDS[side]:
        gap = rest[dlib(upper)] - rest[dlib(lower)]
        ratios.append((moved[dlib(upper)] - moved[dlib(lower)]) @ gap / (gap @ gap))
    return float(np.mean(ratios))


def jaw_ratio(model: BlendshapeModel, shape: str = "jawOpen") -> float:
    """Mouth opening of `shape`, relative to the model's own mouth size."""
    neutral = model.landmark_positions()
    return (mouth_opening(model.landmark_positions(model.shape(shape))) - mouth_opening(neutral)) / mouth_size(neutral)


def far_vertices(model: BlendshapeModel, spans: float = 1.25) -> np.ndarray:
    """Vertices farther than `spans` landmark-spans from every landmark (the back of the head, a long neck)."""
    from scipy.spatial import cKDTree

    points = model.landmark_positions()
    d, _ = cKDTree(points).query(model.neutral)
    return d > spans * np.linalg.norm(np.ptp(points, axis=0))


def _area_vectors(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals `(m,3)`: a flip is a change of sign, which needs no unit length."""
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return np.cross(b - a, c - a)


def shape_report(rig: BlendshapeModel, source: BlendshapeModel) -> dict:
    """Per key shape: mean/max displacement (avatar units), flipped triangles, far drift, semantic ratios."""
    rest = _area_vectors(rig.neutral, rig.faces)
    far = far_vertices(rig)
    out = {}
    for i, name in enumerate(rig.names):
        disp = np.sqrt(np.einsum("vi,vi->v", rig.deltas[i], rig.deltas[i]))
        flipped = np.einsum("fi,fi->f", _area_vectors(rig.neutral + rig.deltas[i], rig.faces), rest) < 0
        entry = {
            "mean_displacement": float(disp.mean()),
            "max_displacement": float(disp.max()),
            "flipped_triangles": int(flipped.sum()),
            "far_drift": float(disp[far].mean()) if far.any() else 0.0,
        }
        if name.startswith("eyeBlink_"):
            side = name[-1]
            entry["eyelid_gap_ratio"] = blink_ratio(rig, name, side)
            entry["source_eyelid_gap_ratio"] = blink_ratio(source, name, side)
        if name == "jawOpen":
            entry["jaw_open_ratio"] = jaw_ratio(rig)
            entry["source_jaw_open_ratio"] = jaw_ratio(source)
        out[name] = entry
    return out
