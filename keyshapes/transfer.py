"""Step 4: landmark-guided deformation transfer (paper §4.3, eqs. 15-19), factorised once for all key shapes.

Unknown: the displacement Δ `(n,3)` of the avatar's vertices for one key shape. Energy (eq. 19 plus ES):

    wd·Ed   Σ_pairs ‖S_s P_t − T_t‖²      the source face's deformation on the avatar face (eq. 15)
  + wl·El   Σ_i ‖A_k R_k u_i − ũ_i‖²      the landmark motion carried into the avatar's parts (eq. 16)
  + ws·ES   Σ_adj ‖(T_i − Ŝ_i) − (T_j − Ŝ_j)‖²   smoothness of the departure from the transferred gradients (eq. 10)
  + wi·EI   Σ_unpaired ‖T_i − P_i‖²       faces no correspondence reaches keep their shape (eq. 11)
  + anchor  Σ_far a_v ‖Δ_v‖²              far from every landmark, a weak pull to the neutral

Why ES and EI are measured this way: taken literally, ‖T_i − T_j‖² and ‖T_i − I‖² penalise the right answer
(the source's own deformation varies from face to face and is not the identity) and shrink every key shape
toward the neutral, the eyelids-close-a-third failure. Measured from the transferred gradients Ŝ they vanish on
a faithful transfer, and on faces with no correspondence (Ŝ = identity) they are exactly eqs. 10 and 11.

Gradients do not fix translation: the landmarks do on the face, the anchor far from it, so the back of the head
does not drift. The matrix depends on the avatar, the pairs and the landmarks only: it is factorised once, and
every key shape is a back-substitution of three columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .gradients import gradient_operator, smoothness_operator, to_rows
from .solver import Factorised


@dataclass(frozen=True)
class TransferWeights:
    """The paper's values (§4.3.3) as defaults; `sumner()` is the baseline with Ed only."""

    wd: float = 1.0
    wl: float = 100.0
    ws: float = 10.0
    wi: float = 1.0
    anchor: float = 1.0

    @staticmethod
    def sumner() -> "TransferWeights":
        """Sumner & Popović 2004: the deformation term alone (with the same translation fix)."""
        return TransferWeights(wl=0.0, ws=0.0)


def far_weights(vertices: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """Anchor weights `(n,)` in [0,1]: 0 within one landmark-span of every landmark, rising to 1 at 1.5 spans.

    The span is the diagonal of the landmarks' bounding box (brows to chin, ear to ear of the face).
    """
    from scipy.spatial import cKDTree

    span = np.linalg.norm(np.ptp(landmarks, axis=0))
    d, _ = cKDTree(landmarks).query(vertices)
    return np.clip((d / span - 1.0) / 0.5, 0.0, 1.0) ** 2


class Transfer:
    """The factorised system of eq. 19 for one avatar (aligned to the source) and one correspondence list."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, landmark_matrix: sp.spmatrix, pairs: np.ndarray,
                 n_source_faces: int, length: float, weights: TransferWeights = TransferWeights(),
                 anchor: np.ndarray | None = None):
        n, m = len(vertices), len(faces)
        self.landmark_matrix = sp.csr_matrix(landmark_matrix)
        self.g, self.projectors = gradient_operator(vertices, faces)
        count = np.bincount(pairs[:, 1], minlength=m).astype(np.float64)
        self.paired = count > 0
        # Mean source gradient per avatar face, over its pairs: Ed summed over pairs equals count·‖mean − T‖².
        self.average = sp.csr_matrix(
            (1.0 / count[pairs[:, 1]], (pairs[:, 1], pairs[:, 0])), shape=(m, n_source_faces)
        )
        metric = sp.diags(np.repeat(weights.wd * count + weights.wi * (~self.paired), 3))
        if weights.ws > 0:
            d = smoothness_operator(faces)
            metric = metric + weights.ws * (d.T @ d)
        # Normal equations GᵀMG Δ = GᵀM δ: the departures δ vanish on unpaired faces, so EI adds to the matrix only.
        self._rhs_face = (self.g.T @ metric).tocsr()
        pos = 1.0 / length**2
        a = np.zeros(n) if anchor is None else weights.anchor * anchor
        k = self._rhs_face @ self.g + pos * weights.wl * (self.landmark_matrix.T @ self.landmark_matrix)
        k = k + sp.diags(pos * (a + 1e-9))  # the ridge pins parts that nothing else reaches
        self._pos_wl = pos * weights.wl
        self.n, self.m = n, m
        self.matrix = k.tocsc()
        self.factor = Factorised(self.matrix)

    def targets(self, source_gradients: np.ndarray) -> np.ndarray:
        """Departures ``(Ŝ_t − I) P_t`` `(k, m, 3, 3)` of the transferred gradients; zero on unpaired faces."""
        k = len(source_gradients)
        flat = np.moveaxis(source_gradients, 0, 1).reshape(source_gradients.shape[1], k * 9)
        mean = (self.average @ flat).reshape(self.m, k, 3, 3).transpose(1, 0, 2, 3)
        mean[:, ~self.paired] = np.eye(3)
        return (mean - np.eye(3)) @ self.projectors

    def rhs(self, source_gradients: np.ndarray, landmark_motion: np.ndarray) -> np.ndarray:
        """Right-hand sides `(n, 3k)` for key shapes with gradients `(k, ms, 3, 3)` and landmark motion `(k,51,3)`."""
        k = len(source_gradients)
        departures = to_rows(self.targets(source_gradients))  # (k, 3m, 3)
        b = self._rhs_face @ np.moveaxis(departures, 0, 1).reshape(3 * self.m, 3 * k)
        if self._pos_wl:
            b += self._pos_wl * (self.landmark_matrix.T @ np.moveaxis(landmark_motion, 0, 1).reshape(-1, 3 * k))
        return b

    def solve(self, source_gradients: np.ndarray, landmark_motion: np.ndarray, batch: int = 8,
              progress=None) -> np.ndarray:
        """Displacements `(k, n, 3)` of all key shapes: batched back-substitutions of `batch` shapes
        (3·batch columns) at a time, which keeps the right-hand sides in cache; `progress(done, total)`."""
        k = len(source_gradients)
        out = np.empty((k, self.n, 3))
        for start in range(0, k, batch):
            chunk = slice(start, min(start + batch, k))
            x = self.factor.solve(self.rhs(source_gradients[chunk], landmark_motion[chunk]))
            out[chunk] = np.moveaxis(x.reshape(self.n, -1, 3), 1, 0)
            if progress:
                progress(chunk.stop, k)
        return out
