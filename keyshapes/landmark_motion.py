"""Per-part landmark motion (paper §4.3.2, eqs. 16-18): carry each source landmark's motion into the avatar's
part, rotated into the part's frame and scaled by the part's size ratio."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .landmarks import PARTS, dlib
from .quality import eyelid_gap, mouth_size

# L'_k of eq. 17: the landmarks that fix each part's orientation. A brow alone is a curve whose best-fit plane is
# often horizontal, so the brows borrow their eye's points. The nose's own points lie closest to the sagittal
# plane (the bridge is a line down its middle), so its frame comes from the inner eye corners and the nostril
# wings, a frontal quadrilateral. The mouth uses its outer contour.
ORIENTATION_POINTS = {
    "brow_right": np.r_[PARTS["brow_right"], PARTS["eye_right"]],
    "brow_left": np.r_[PARTS["brow_left"], PARTS["eye_left"]],
    "nose": np.array([dlib(39), dlib(42), dlib(31), dlib(35), dlib(33)]),
    "eye_right": PARTS["eye_right"],
    "eye_left": PARTS["eye_left"],
    "mouth": np.arange(dlib(48), dlib(60)),
}
RATIO_RANGE = (0.25, 4.0)  # a part more than 4x bigger or smaller is a landmark mistake, not a design
THIN = 0.25  # a part whose depth is under a quarter of its width has no meaningful depth ratio


def part_rotation(points: np.ndarray, forward=(0.0, 0.0, 1.0), right=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Eq. 17: R `(3,3)` taking the part's normal n_k (smallest singular vector of its landmark differences) to z.

    The twist about z is fixed by projecting the model's x axis into the part's plane, and n_k points toward
    the face's forward direction, so source and avatar frames agree (both are in the source's frame here).
    """
    centred = points - points.mean(axis=0)
    n = np.linalg.svd(centred)[2][-1]
    if n @ np.asarray(forward) < 0:
        n = -n
    x = np.asarray(right, dtype=np.float64) - (np.asarray(right) @ n) * n
    if np.linalg.norm(x) < 1e-8:  # the part faces sideways: fall back to the up axis for the twist
        x = np.cross([0.0, 1.0, 0.0], n)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(n, x), n])


@dataclass
class PartFrames:
    """Per part: rotations of source and avatar (eq. 17) and the size ratio A_k (eq. 18)."""

    rotation_source: dict
    rotation_avatar: dict
    ratio: dict

    def motion(self, source_motion: np.ndarray) -> np.ndarray:
        """Eq. 16's target ``R_{k,t}ᵀ A_k R_{k,s} u_i`` for source landmark motions `(..., 51, 3)`."""
        out = np.zeros_like(source_motion)
        for part, idx in PARTS.items():
            m = self.rotation_avatar[part].T @ np.diag(self.ratio[part]) @ self.rotation_source[part]
            out[..., idx, :] = source_motion[..., idx, :] @ m.T
        return out


def part_frames(source_landmarks: np.ndarray, avatar_landmarks: np.ndarray) -> PartFrames:
    """Eqs. 17-18 for the six parts, from the 51 landmark positions of source and (aligned) avatar."""
    rs, rt, ratio = {}, {}, {}
    for part, idx in PARTS.items():
        rs[part] = part_rotation(source_landmarks[ORIENTATION_POINTS[part]])
        rt[part] = part_rotation(avatar_landmarks[ORIENTATION_POINTS[part]])
        size_s = np.ptp(source_landmarks[idx] @ rs[part].T, axis=0)
        size_t = np.ptp(avatar_landmarks[idx] @ rt[part].T, axis=0)
        a = size_t / np.maximum(size_s, 1e-12)
        if part == "mouth":
            # The closed mouth says nothing of its opening range: use nose bottom to lower-lip centre, z = 1.
            a[1] = mouth_size(avatar_landmarks) / mouth_size(source_landmarks)
            a[2] = 1.0
        elif part.startswith("eye"):
            # Likewise an eye's bounding box mixes the tilt of its corners with the lid opening a blink closes.
            side = "L" if part.endswith("left") else "R"
            a[1] = eyelid_gap(avatar_landmarks, side) / eyelid_gap(source_landmarks, side)
        if part != "mouth" and size_s[2] < THIN * size_s[0]:
            a[2] = np.sqrt(a[0] * a[1])
        ratio[part] = np.clip(a, *RATIO_RANGE)
    return PartFrames(rs, rt, ratio)

