"""Step 4: landmark-guided deformation transfer (paper §4.3, eqs. 15-19), factorised once for all key shapes.

Unknown: the displacement Δ `(n,3)` of the avatar's vertices for one key shape. Energy (eq. 19 plus ES):

    wd·Ed   Σ_f a_f ‖Ŝ_f P_f − T_f‖²      the source's deformation on each avatar face (eq. 15)
  + wl·El   Σ_i ‖M_k u_i − ũ_i‖²          landmark motion carried into the parts (eqs. 16-18), lids heavier
  + wv·Ev   Σ_v a_v ‖J_v d_v − Δ_v‖²      every vertex as a weak landmark (the paper method only, see below)
  + ws·ES   Σ_adj ‖(T_i − Ŝ_i) − (T_j − Ŝ_j)‖²   smoothness of the departure from the transferred gradients (eq. 10)
  + wi·EI   Σ_unpaired a_f ‖T_f − P_f‖²   faces no correspondence reaches keep their shape (eq. 11)
  + anchor  Σ_far a_v ‖Δ_v‖²              far from every landmark, a weak pull to the neutral

What Ŝ_f is, is where the two methods differ (`PairedTargets`, `SampledTargets`): Sumner's mean of the paired
source faces' gradients, or the paper method's, measured under the face and carried into its frame.

Ev extends El from the 51 landmarks to every vertex the source reaches, at about 1/10,000 of El's weight per
vertex: each vertex's own source motion d_v (sampled under it) carried into its frame J_v. Gradients fix shape,
not position; on a coarse mesh a small error in each face's gradient adds up over the path to the nearest
landmark. Ev ties every vertex weakly to where the source says it goes (ICT identity 1, cartoon at 1/3 of the
faces: mean error 0.233 -> 0.188, at full resolution 0.192 -> 0.171). Five times heavier it gained another
0.01 and folded the statues' stretched lips (Demosthenes' jawOpen: 84 flipped triangles against 31).

Why the lids weigh more in El (`TransferWeights.lids`, five times the other landmarks): a lid is a few faces
between two landmarks a few millimetres apart, and Ed, sampled from a registration that aligns a sideways eye
only roughly, pulls it back open. On the goat (eyes that face sideways) the blink left 0.37 / 0.26 of the lid
gap open with its targets shut to ICT's 0.05 (`landmark_motion.lid_gaps`); five times heavier, 0.15 / 0.12
(six triangles flip on the left lid's coarse faces). The truth benchmark pays a little: ICT identity 5, cartoon
at 1/3 of the faces, mean error 0.196 -> 0.200 (the identity's own blink leaves 0.20 of its gap, ICT's 0.05).

Why ES and EI are measured from Ŝ: taken literally, ‖T_i − T_j‖² and ‖T_i − I‖² penalise the right answer
(the source's own deformation varies from face to face and is not the identity) and shrink every key shape
toward the neutral, the eyelids-close-a-third failure. Measured from the transferred gradients Ŝ they vanish on
a faithful transfer, and on faces with no correspondence (Ŝ = identity) they are exactly eqs. 10 and 11.

Why Ed and EI weigh each face by its area a_f (in mean source faces): a sum over faces counts a surface meshed
three times more coarsely a third as much, while ES, a sum of differences between neighbours, stays the same
integral at any density; unweighted, coarse avatars came out smoothed (remeshed ICT 1/3: mean error 0.145
against 0.071 at full resolution).

Gradients do not fix translation: the landmarks do on the face, the anchor far from it, so the back of the head
does not drift. The matrix depends on the avatar, its face weights and the landmarks only: it is factorised
once, and every key shape is a back-substitution of three columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from rgbd_retarget.keyshapes.landmarks import dlib

from .cores import runs, spread, zeros
from .gradients import smoothness_operator, unique_edges
from .landmark_motion import LID_PAIRS
from .solver import Factorised


@dataclass(frozen=True)
class TransferWeights:
    """The paper's values (§4.3.3) as defaults; `sumner()` is the baseline with Ed only."""

    wd: float = 1.0
    wl: float = 100.0
    ws: float = 10.0
    wi: float = 1.0
    wv: float = 0.02
    anchor: float = 1.0
    lids: float = 5.0  # El's weight on the eight lid points, relative to the other landmarks'

    @staticmethod
    def sumner() -> "TransferWeights":
        """Sumner & Popović 2004: the deformation term alone (with the same translation fix)."""
        return TransferWeights(wl=0.0, ws=0.0, wv=0.0, lids=1.0)


def far_weights(vertices: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """Anchor weights `(n,)` in [0,1]: 0 within one landmark-span of every landmark, rising to 1 at 1.5 spans.

    The span is the diagonal of the landmarks' bounding box (brows to chin, ear to ear of the face).
    """
    from scipy.spatial import cKDTree

    span = np.linalg.norm(np.ptp(landmarks, axis=0))
    d, _ = cKDTree(landmarks).query(vertices)
    return np.clip((d / span - 1.0) / 0.5, 0.0, 1.0) ** 2


JUMP = 5.0  # a source motion that changes by more than five edge lengths across one edge is a tear, not a stretch


def sampled_motion(sample: sp.csr_matrix, source_deltas: np.ndarray) -> np.ndarray:
    """Every key shape's source motion `(n, k, 3)` at the avatar's vertices, sampled under them (`sample`, the
    `(n, source vertices)` weights of `correspondence.vertex_samples`), from the source's deltas `(k, N, 3)`."""
    k, n_source = source_deltas.shape[:2]
    return (sample @ np.moveaxis(source_deltas, 0, 1).reshape(n_source, -1)).reshape(sample.shape[0], k, 3)


def torn_faces(faces: np.ndarray, registered: np.ndarray, moved: np.ndarray, apart, block: int = 4096) -> np.ndarray:
    """`(m,)` bool: faces with an edge across which a sampled source motion `moved` `(n,k,3)` changes by more than
    `JUMP` edge lengths of the registered mesh `(n,3)` and whose two samples lie apart on the source's surface
    (`apart(a, b)`, vertex pairs); see `SampledTargets`."""
    n = len(moved)
    edges = unique_edges(faces)
    length = np.linalg.norm(registered[edges[:, 0]] - registered[edges[:, 1]], axis=1)
    worst = np.empty(len(edges))
    for start in range(0, len(edges), block):  # a block of edges at a time: (block, k, 3) stays small
        a, b = edges[start:start + block].T
        change = moved[a] - moved[b]
        worst[start:start + block] = np.einsum("ekc,ekc->ek", change, change).max(axis=1)
    steep = edges[np.sqrt(worst) > JUMP * np.maximum(length, 1e-300)]
    torn = steep[apart(steep[:, 0], steep[:, 1])] if len(steep) else steep
    if not len(torn):
        return np.zeros(len(faces), dtype=bool)
    # a face is across a jump where one of its edges is torn: edges compared as one integer each
    sides = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1), axis=2).astype(np.int64)
    torn = torn.astype(np.int64)
    return np.isin(sides[..., 0] * n + sides[..., 1], torn[:, 0] * n + torn[:, 1]).any(axis=1)


class PairedTargets:
    """Sumner & Popović's Ŝ (eq. 15 as written): per avatar face, the mean gradient of the source faces paired
    with it (eq. 14), the identity where none is. Ed summed over the pairs is count·‖mean − T‖²."""

    def __init__(self, pairs: np.ndarray, m: int, source_gradients: np.ndarray, projectors: np.ndarray,
                 weights: "TransferWeights"):
        count = np.bincount(pairs[:, 1], minlength=m).astype(np.float64)
        self.paired = count > 0
        self.weight = weights.wd * count + weights.wi * (~self.paired)
        self._average = sp.csr_matrix((1.0 / count[pairs[:, 1]], (pairs[:, 1], pairs[:, 0])),
                                      shape=(m, source_gradients.shape[1]))
        self._gradients, self._projectors, self.m = source_gradients, projectors, m
        self.vertex_weight = None  # no vertex targets (Ev)
        self.jumps = np.zeros(m, dtype=bool)  # nothing is sampled, so nothing jumps

    def __len__(self) -> int:
        return len(self._gradients)

    def __call__(self, chunk: slice) -> tuple[np.ndarray, None]:
        """Departures ``(Ŝ_t − I) P_t`` of key shapes `chunk` in G's row layout `(3m, 3c)` (row 3f + j, column
        3t + i: entry (i, j) of shape t's on face f; zero on unpaired faces), and no vertex targets."""
        s = self._gradients[chunk]
        k = len(s)
        mean = (self._average @ np.moveaxis(s, 0, 1).reshape(s.shape[1], k * 9)).reshape(self.m, k, 3, 3)
        mean[~self.paired] = np.eye(3)
        departures = (mean - np.eye(3)) @ self._projectors[:, None]  # [f, t, i, j]
        return np.ascontiguousarray(departures.transpose(0, 3, 1, 2)).reshape(3 * self.m, 3 * k), None


class SampledTargets:
    """The paper method's Ŝ: the source's deformation under each avatar face, carried into the face's frame.

    *Measured under the face*: the source displacement is sampled at the closest valid source point of each
    registered avatar vertex (`sample`), and Ŝ_f − P_f is its gradient over the avatar face. A coarse face that
    covers a crease of the source gets the gradient of the crease's ends, which is what its three vertices can
    follow, not the mean of its pieces; at equal density the two agree. Remeshed ICT 1/3: mean error 0.125 ->
    0.055 (full resolution 0.043).

    *Carried into the face's frame*: Ŝ is a deformation of the source's surface, and the avatar's surface is
    that surface mapped by the registration's inverse, face by face J_f (`local_maps`). The deformation seen on
    the avatar is J_f Ŝ J_f⁻¹, the dense form of eq. 16's ``R_tᵀ A R_s`` (rotate out of the source's frame,
    scale, rotate into the avatar's). Copied unrotated (eq. 15 as written) a jaw drops straight down on a muzzle
    that points forward and a blink closes along the face's axis on an eye that faces sideways (ICT identity 1,
    long muzzle: mean error 0.51 -> 0.33; muzzle with side eyes 0.66 -> 0.37).
    Departures are ``J_f (D_f E_f⁺)``: with E_f = J_f E_reg the conjugation's right factor folds into G.

    *Where the sampling jumps*: a face whose corners land on two sides of an opening of the source (a statue's
    fused lips, whose registered vertices fall on ICT's upper and lower lip) sees the opening as a tear, and its
    sampled gradient as a stretch of ten or twenty times that folds the surface (Nefertiti's jawOpen: spikes
    under the lip, 33 flipped triangles). Faces with an edge across which some source shape's sampled motion
    changes by more than `JUMP` edge lengths, and whose two samples are not near each other on the source's
    skin (`apart`: closed lips touch in space, not on the skin; `torn_faces` finds them), take Sumner's mean
    gradient instead (`fallback()`, built only then), and their vertices drop out of Ev (Nefertiti: 3 flipped
    triangles). A steep edge alone is no tear: the source's own lid margins change by 8 edge lengths across one
    edge in a blink.
    """

    def __init__(self, g: sp.csr_matrix, faces: np.ndarray, moved: np.ndarray, sampled: np.ndarray,
                 jumps: np.ndarray, carry: np.ndarray, area: np.ndarray, weights: "TransferWeights", fallback=None):
        self._g, self._k = g, moved.shape[1]
        self.m, self.n = len(faces), len(moved)
        self._moved, self.jumps = moved, jumps
        self._fallback = fallback() if self.jumps.any() and fallback is not None else None
        self.paired = sampled[faces].all(axis=1) & (~self.jumps | (self._fallback is not None))
        self.weight = area * np.where(self.paired, weights.wd, weights.wi)
        # Ev per vertex: a third of each adjacent face's area, and the area-weighted mean of their maps J_f.
        share = sp.csr_matrix((np.repeat(area / 3, 3), (faces.ravel(), np.repeat(np.arange(self.m), 3))),
                              shape=(self.n, self.m))
        vertex_area = np.asarray(share.sum(axis=1)).ravel()
        smooth = np.ones(self.n, dtype=bool)
        smooth[faces[self.jumps].ravel()] = False
        self.vertex_weight = weights.wv * vertex_area * sampled * smooth
        mean = sp.diags(1.0 / np.maximum(vertex_area, 1e-300)) @ share
        # kept transposed: the per-chunk products below are then plain batched matmuls over contiguous rows
        self._vertex_carry_t = np.ascontiguousarray((mean @ carry.reshape(self.m, 9)).reshape(self.n, 3, 3)
                                                    .transpose(0, 2, 1))
        self._carry_t = np.ascontiguousarray(carry.transpose(0, 2, 1))

    def __len__(self) -> int:
        return self._k

    def __call__(self, chunk: slice) -> tuple[np.ndarray, np.ndarray]:
        """Departures of key shapes `chunk` in G's row layout `(3m, 3c)` (as `PairedTargets`; zero where the
        source does not reach) and the vertex targets ``J_v d_v`` of Ev `(n, 3c)` (column 3t + i)."""
        moved = np.ascontiguousarray(self._moved[:, chunk])  # (n, c, 3)
        k = moved.shape[1]
        grads = (self._g @ moved.reshape(self.n, 3 * k)).reshape(self.m, 3 * k, 3)  # [f, (j, t), r] = (D E⁺)[r, j]
        out = (grads @ self._carry_t).reshape(self.m, 3, k, 3)  # [f, j, t, i] = (J D E⁺)[i, j]
        if self._fallback is not None:
            out[self.jumps] = self._fallback(chunk)[0].reshape(self.m, 3, k, 3)[self.jumps]
        out[~self.paired] = 0.0
        return out.reshape(3 * self.m, 3 * k), (moved @ self._vertex_carry_t).reshape(self.n, 3 * k)


class Transfer:
    """The factorised system of eq. 19 for one avatar (aligned to the source) and one set of targets."""

    def __init__(self, g: sp.csr_matrix, faces: np.ndarray, landmark_matrix: sp.spmatrix, targets, length: float,
                 weights: TransferWeights = TransferWeights(), anchor: np.ndarray | None = None):
        n, m = g.shape[1], len(faces)
        # each landmark's row scaled by the square root of its weight (the lids' `weights.lids`, the rest 1)
        self._landmark_scale = np.ones(landmark_matrix.shape[0])
        self._landmark_scale[[dlib(i) for pair in LID_PAIRS for i in pair]] = np.sqrt(weights.lids)
        self.landmark_matrix = sp.diags(self._landmark_scale) @ sp.csr_matrix(landmark_matrix)
        self.g, self.targets = g, targets
        metric = sp.diags(np.repeat(targets.weight, 3))
        if weights.ws > 0:
            d = smoothness_operator(faces)
            metric = metric + weights.ws * (d.T @ d)
        # Normal equations GᵀMG Δ = GᵀM δ: the departures δ vanish on unpaired faces, so EI adds to the matrix only.
        self._rhs_face = (self.g.T @ metric).tocsr()
        pos = 1.0 / length**2
        a = np.zeros(n) if anchor is None else weights.anchor * anchor
        k = self._rhs_face @ self.g + pos * weights.wl * (self.landmark_matrix.T @ self.landmark_matrix)
        k = k + sp.diags(pos * (a + 1e-9))  # the ridge pins parts that nothing else reaches
        self._pos_wv = None if targets.vertex_weight is None else pos * targets.vertex_weight
        if self._pos_wv is not None:
            k = k + sp.diags(self._pos_wv)
        self._pos_wl = pos * weights.wl
        self.n, self.m = n, m
        self.matrix = k.tocsc()
        self.factor = Factorised(self.matrix)

    def rhs(self, chunk: slice, landmark_motion: np.ndarray) -> np.ndarray:
        """Right-hand sides `(n, 3c)` for the key shapes `chunk`, with landmark motion `(k,51,3)`."""
        departures, positions = self.targets(chunk)
        c = departures.shape[1] // 3
        b = self._rhs_face @ departures
        if positions is not None:
            b += self._pos_wv[:, None] * positions
        if self._pos_wl:
            motion = np.moveaxis(landmark_motion[chunk], 0, 1).reshape(-1, 3 * c) * self._landmark_scale[:, None]
            b += self._pos_wl * (self.landmark_matrix.T @ motion)
        return b

    def solve(self, landmark_motion: np.ndarray, batch: int = 8, progress=None, cores: int = 1) -> np.ndarray:
        """Displacements `(k, n, 3)` of all key shapes: batched back-substitutions of about `batch` shapes
        (3·batch columns) at a time, which keeps the right-hand sides in cache; `progress(done, total)`.

        With `cores` > 1 the batches are shared out in runs of consecutive shapes, every run after the first
        solved by a forked copy of this process (`cores.spread`) into memory shared with it: each has the factor
        already, and the solves, which hold Python's lock, run side by side. The answer is the same to the bit.
        """
        k = len(self.targets)
        chunks = [slice(int(c[0]), int(c[-1]) + 1) for c in np.array_split(np.arange(k), -(-k // batch))]
        shares = runs(len(chunks), cores)
        out = zeros((k, self.n, 3), shared=len(shares) > 1)

        def solve_run(run):
            for i in run:
                x = self.factor.solve(self.rhs(chunks[i], landmark_motion))
                out[chunks[i]] = np.moveaxis(x.reshape(self.n, -1, 3), 1, 0)
                if progress and run is shares[0]:  # this process's share as it goes, the children's at the end
                    progress(chunks[i].stop, k)

        spread(solve_run, shares)
        if progress:
            progress(k, k)
        return out
