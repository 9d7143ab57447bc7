"""Step 1 of the pipeline: rescale (eq. 9) and similarity-align the avatar to the source by the landmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rgbd_retarget.keyshapes.errors import InputError


@dataclass
class Similarity:
    """``x -> scale * R x + t``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        return self.scale * x @ self.rotation.T + self.translation

    def apply_vectors(self, d: np.ndarray) -> np.ndarray:
        return self.scale * d @ self.rotation.T

    def inverse_vectors(self, d: np.ndarray) -> np.ndarray:
        """Displacements back into the unaligned frame (they do not translate)."""
        return (d @ self.rotation) / self.scale

    def then(self, other: "Similarity") -> "Similarity":
        """`other` applied after `self`."""
        return Similarity(
            other.scale * self.scale, other.rotation @ self.rotation, other.apply(self.translation),
        )


def bbox_rescale(avatar: np.ndarray, source: np.ndarray) -> float:
    """Eq. 9: ``(xs + ys + zs) / (xt + yt + zt)`` from the bounding-box sizes of source and avatar."""
    denom = np.ptp(avatar, axis=0).sum()
    if not np.isfinite(denom) or denom <= 0:
        raise InputError("the avatar has no extent (all vertices coincide)")
    return float(np.ptp(source, axis=0).sum() / denom)


def umeyama(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """Least-squares similarity `(s, R, t)` taking points `src (k,3)` onto `dst (k,3)` (Umeyama 1991)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    var = (a**2).sum() / len(src)
    u, sigma, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1
    r = u @ d @ vt
    s = float(np.trace(np.diag(sigma) @ d) / var)
    return Similarity(s, r, mu_d - s * r @ mu_s)


@dataclass
class Affine:
    """``x -> A x + t``."""

    matrix: np.ndarray
    translation: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        return x @ self.matrix.T + self.translation


def affine_near(src: np.ndarray, dst: np.ndarray, stiffness: float = 0.01) -> Affine:
    """The affine map taking points `src (k,3)` onto `dst (k,3)` in least squares, held near their Umeyama
    similarity by ``stiffness · k · var(src) · |A - sR|²`` (five points fix an affine map only just; the pull
    keeps a flat set from folding it)."""
    sim = umeyama(src, dst)
    x = np.c_[src, np.ones(len(src))]
    pull = stiffness * ((src - src.mean(axis=0)) ** 2).sum() * np.diag([1.0, 1.0, 1.0, 0.0])
    near = np.c_[sim.scale * sim.rotation, sim.translation]
    m = np.linalg.solve(x.T @ x + pull, x.T @ dst + pull @ near.T).T
    return Affine(m[:, :3], m[:, 3])


def check_landmark_geometry(points: np.ndarray, where: str = "avatar landmarks") -> None:
    """Refuse landmarks that cannot fix a similarity: coincident or (nearly) collinear."""
    centred = points - points.mean(axis=0)
    sigma = np.linalg.svd(centred, compute_uv=False)
    if sigma[0] <= 0:
        raise InputError(f"{where}: all 51 landmarks coincide; place them on the face's features")
    if sigma[1] < 1e-3 * sigma[0]:
        raise InputError(f"{where}: the landmarks are collinear; place them on the brows, eyes, nose and mouth")
    dist = np.linalg.norm(points[:, None] - points[None], axis=2) + np.eye(len(points)) * sigma[0]
    if dist.min() < 1e-6 * sigma[0]:
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        raise InputError(f"{where}: landmarks {i} and {j} coincide; each landmark needs its own point")


def align_to_source(avatar_vertices: np.ndarray, avatar_landmarks: np.ndarray, source_vertices: np.ndarray,
                    source_landmarks: np.ndarray) -> Similarity:
    """Eq. 9's rescale, then the Umeyama similarity of the rescaled landmarks onto the source's."""
    check_landmark_geometry(avatar_landmarks)
    s = bbox_rescale(avatar_vertices, source_vertices)
    pre = Similarity(s, np.eye(3), np.zeros(3))
    return pre.then(umeyama(pre.apply(avatar_landmarks), source_landmarks))
