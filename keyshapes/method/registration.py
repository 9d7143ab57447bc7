"""Step 2: non-rigid registration of the avatar neutral onto the source surface (paper §4.2.2, eqs. 10-13)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .closest import Surface
from .gradients import gradient_operator, smoothness_operator, vertex_normals
from . import solver


@dataclass(frozen=True)
class RegistrationWeights:
    """One round of eq. 13: ``ws·ES + wi·EI + wc·EC``."""

    ws: float
    wi: float
    wc: float


# The paper's schedule: four rounds, the first without closest points. Its first round's EI (0.1 in the paper)
# is the later rounds' 0.001: that round moves the landmarks alone, and a stronger EI there pulls every other
# vertex back toward its rest place, so a long snout is compressed at its landmarks and stays stretched between
# them, where the closest points of the later rounds, which pull onto the source and not along it, leave it.
# ICT identity 1 against its truth, mean relative error: long muzzle 0.302 -> 0.273 (remeshed to 1/3: 0.359 ->
# 0.328), squashed face 0.113 -> 0.098, muzzle with side-facing eyes 0.319 -> 0.292, the unwarped face 0.040 both
# ways. (A smooth map of space through the landmarks as the first guess did better on these warps, 0.21 on the
# muzzle, but it carries the face's landmarks on into the neck: Nefertiti's throat was registered 2 cm up under
# ICT's chin, and her jawOpen folded there, 115 flipped triangles against 2.)
PAPER_SCHEDULE = (
    RegistrationWeights(1.0, 0.001, 0.0),
    RegistrationWeights(1.0, 0.001, 1.0),
    RegistrationWeights(1.0, 0.001, 1.0),
    RegistrationWeights(1.0, 0.001, 1.0),
)
HARD = 1e5  # the landmark constraints of eq. 13, as a penalty this much stiffer than the other terms


def register(vertices: np.ndarray, faces: np.ndarray, landmark_matrix: sp.spmatrix, target_landmarks: np.ndarray,
             source: Surface, length: float, schedule=PAPER_SCHEDULE, progress=None) -> np.ndarray:
    """Deform the avatar `(n,3)` onto `source`, landmarks pinned to `target_landmarks (51,3)`; returns `(n,3)`.

    ES (eq. 10) and EI (eq. 11) measure each face's deformation from the avatar's rest shape; EC (eq. 12) pulls
    each vertex to its closest valid source point (normals within 90°), recomputed every round. Position terms
    are in units of `length` (the source's mean edge), so the paper's weights do not depend on the mesh's units.
    """
    g, _ = gradient_operator(vertices, faces)
    d = smoothness_operator(faces)
    smooth = (g.T @ (d.T @ d) @ g).tocsr()
    ident = (g.T @ g).tocsr()
    pin = (HARD / length**2) * (landmark_matrix.T @ landmark_matrix)
    pin_rhs = (HARD / length**2) * (landmark_matrix.T @ (target_landmarks - landmark_matrix @ vertices))
    ridge = sp.identity(len(vertices)) * (1e-9 / length**2)  # fixes parts no term reaches; negligible elsewhere
    current = vertices.copy()
    factor, key = None, None
    for i, w in enumerate(schedule):
        rhs = pin_rhs.copy()
        weight = np.zeros(len(vertices))
        if w.wc > 0:
            target, _, valid = source.closest_valid(current, vertex_normals(current, faces))
            weight = (w.wc / length**2) * valid
            rhs += weight[:, None] * (target - vertices)
        # rounds with the same weights and the same vertices finding a valid point have the same matrix (the
        # paper's last three rounds, on most avatars): factorise it once; every round's matrix has one pattern,
        # so on a small system the ordering and symbolic analysis are made once too (`solver.for_a_run`)
        if key is None or key[0] != w or not np.array_equal(key[1], weight):
            k = w.ws * smooth + w.wi * ident + pin + ridge + sp.diags(weight)
            factor, key = (solver.for_a_run(k) if factor is None else factor.refactor(k)), (w, weight)
        current = vertices + factor.solve(rhs)
        if progress:
            progress(i + 1, len(schedule))
    return current
