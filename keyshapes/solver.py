"""A sparse symmetric positive-definite system, factorised once and solved for many right-hand sides."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class Factorised:
    """`K` factorised with SuperLU under a symmetric (minimum-degree on K + Kᵀ) ordering and no pivoting,
    which for an SPD matrix is a Cholesky factorisation in LU form. `solve` takes `(n,)` or `(n, r)`."""

    def __init__(self, k: sp.spmatrix):
        self.n = k.shape[0]
        self._lu = spla.splu(
            sp.csc_matrix(k), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    @property
    def fill(self) -> int:
        """Non-zeros of the factors (memory and solve cost scale with it)."""
        return int(self._lu.L.nnz + self._lu.U.nnz)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(rhs, dtype=np.float64))
