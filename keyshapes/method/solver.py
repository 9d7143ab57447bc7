"""Sparse symmetric positive-definite systems: one factorised once and solved for many right-hand sides
(`Factorised`), and one whose ordering is kept for a run of matrices of one pattern (`Refactorised`)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class Factorised:
    """`K` factorised by CHOLMOD's supernodal Cholesky (through cholespy, which ships it in its wheels).

    Chosen over SciPy's SuperLU in LU form for the back-substitutions, which are most of the key shapes' time:
    on the 26.9k-unknown transfer matrix both factor in ~0.6 s, and CHOLMOD solves 24 right-hand sides in a third
    of SuperLU's time (the same answer to 1e-11). `solve` takes `(n,)` or `(n, r)`.
    """

    def __init__(self, k: sp.spmatrix):
        from cholespy import CholeskySolverD, MatrixType

        k = sp.csr_matrix(k)
        k.sum_duplicates()
        self.n = k.shape[0]
        self._solver = CholeskySolverD(self.n, k.indptr.astype(np.int32), k.indices.astype(np.int32),
                                       np.ascontiguousarray(k.data, dtype=np.float64), MatrixType.CSR)

    def refactor(self, k: sp.spmatrix) -> "Factorised":
        """`k` factorised afresh (cholespy keeps no analysis between matrices), as `Refactorised.refactor`."""
        return Factorised(k)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(rhs, dtype=np.float64)
        x = np.empty_like(b)
        self._solver.solve(b, x)
        return x


# Up to this many unknowns QDLDL's kept AMD ordering wins a run of refactorisations; above it CHOLMOD's nested
# dissection and supernodes win, though it orders every matrix anew. The registration of ICT identity 8's skin
# midpoint-subdivided, both ways side by side (one run, a busy host): 44.8k vertices QDLDL 5.97 s, cholespy 4.78 s;
# 178.7k QDLDL 63.9 s, cholespy 24.3 s. bench_keyshapes' 26.9k avatar registers 1.4x faster with QDLDL.
REFACTOR_UP_TO = 30_000


def for_a_run(k: sp.spmatrix) -> "Factorised | Refactorised":
    """A factor of `k` whose `refactor` takes the next matrix of a run of one pattern (the registration's
    rounds): `Refactorised` up to `REFACTOR_UP_TO` unknowns, `Factorised` above."""
    return Refactorised(k) if k.shape[0] <= REFACTOR_UP_TO else Factorised(k)


class Refactorised:
    """`K = P L D Lᵀ Pᵀ` by QDLDL (AMD ordering, simplicial), for a run of matrices of one pattern solved for a
    few right-hand sides each: the registration's rounds.

    cholespy orders every matrix anew by nested dissection (METIS), about half of its factorisation's time
    (perf, on the 26.9k-vertex registration matrix); here the ordering and the symbolic analysis are made once,
    and `refactor` of a matrix with the same pattern costs the numeric factorisation alone. The registration of
    `benchmarks/bench_keyshapes.py`'s avatar: 1.41-1.44x faster than with cholespy, the same answer to 1e-28.
    A right-hand side costs a few milliseconds, so many of them belong to `Factorised`. `solve` takes `(n,)` or
    `(n, r)`. Small systems only: see `for_a_run`.
    """

    def __init__(self, k: sp.spmatrix):
        import qdldl

        self._k = self._canonical(k)
        self._solver = qdldl.Solver(self._k)

    @staticmethod
    def _canonical(k: sp.spmatrix) -> sp.csc_matrix:
        k = sp.csc_matrix(k)
        k.sum_duplicates()
        k.sort_indices()
        return k

    def refactor(self, k: sp.spmatrix) -> "Refactorised":
        """Factorise `k` in place of the matrix before; a matrix of another pattern is analysed afresh."""
        k = self._canonical(k)
        if np.array_equal(k.indptr, self._k.indptr) and np.array_equal(k.indices, self._k.indices):
            self._solver.update(k)
            self._k = k
            return self
        return Refactorised(k)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.asarray(rhs, dtype=np.float64)
        if b.ndim == 1:
            return self._solver.solve(b)
        return np.stack([self._solver.solve(np.ascontiguousarray(c)) for c in b.T], axis=1)
