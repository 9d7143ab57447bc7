"""Deformation gradients of triangle meshes (paper §3.2, eqs. 2-7) as dense arrays and sparse operators."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .solver import Factorised


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals `(m,3)`; zero for degenerate faces."""
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas `(m,)`."""
    e1, e2 = vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals `(n,3)`."""
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    corners = np.repeat(n, 3, axis=0)  # each face's normal at its three corners, in `faces.ravel()` order
    out = np.stack([np.bincount(faces.ravel(), corners[:, c], minlength=len(vertices)) for c in range(3)], axis=1)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def frames(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Eq. 5: ``V = [v2-v1, v3-v1, v4-v1]`` per face `(m,3,3)` (columns), with v4 from eq. 2 (unit normal)."""
    e1 = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    e2 = vertices[faces[:, 2]] - vertices[faces[:, 0]]
    return np.stack([e1, e2, face_normals(vertices, faces)], axis=2)


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Eq. 7: ``S = Ṽ V⁻¹`` per face, `(m,3,3)`, or `(k,m,3,3)` for `deformed` of shape `(k,n,3)`.

    Both V and Ṽ take their fourth vertex from eq. 2, as Sumner & Popović do for the known source meshes.
    Degenerate rest faces get the identity.
    """
    v = frames(rest, faces)
    det = np.linalg.det(v)
    ok = np.abs(det) > 1e-300
    inv = np.zeros_like(v)
    inv[ok] = np.linalg.inv(v[ok])
    deformed = np.asarray(deformed)
    batch = deformed[None] if deformed.ndim == 2 else deformed
    out = np.empty((len(batch), len(faces), 3, 3))
    for i, d in enumerate(batch):
        out[i] = frames(d, faces) @ inv
        out[i, ~ok] = np.eye(3)
    return out[0] if deformed.ndim == 2 else out


def gradient_operator(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Sparse G `(3m, n)` with ``(G @ X)[3f + c, r] = T_f[r, c]``: the deformation gradient of eq. 7 with the
    fourth vertex eliminated.

    In eq. 8 each face's v4 only sets ``T n``, so minimising over it leaves ``T = Ẽ E⁺`` with ``E = [v2-v1, v3-v1]``
    (the gradient-domain form of deformation transfer, Botsch et al. 2006): n unknowns instead of n + m, and
    ``G @ rest = P_f``, the projector onto each face's plane. Also returns the `(m,3,3)` projectors P_f.
    Degenerate faces get zero rows (they constrain nothing).
    """
    m = len(faces)
    e = np.stack([vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]], axis=2)
    gram = np.einsum("mki,mkj->mij", e, e)
    det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
    scale = np.einsum("mii->m", gram)
    ok = det > 1e-12 * scale**2
    pinv = np.zeros((m, 2, 3))
    pinv[ok] = np.linalg.solve(gram[ok], np.transpose(e[ok], (0, 2, 1)))  # (EᵀE)⁻¹Eᵀ
    rows = (3 * np.arange(m)[:, None] + np.arange(3)[None, :]).repeat(3, axis=1).reshape(-1)
    cols = np.stack([faces[:, 0], faces[:, 1], faces[:, 2]], axis=1)[:, None, :].repeat(3, axis=1).reshape(-1)
    vals = np.stack([-pinv[:, 0] - pinv[:, 1], pinv[:, 0], pinv[:, 1]], axis=2).reshape(-1)  # (m, c, corner)
    g = sp.csr_matrix((vals, (rows, cols)), shape=(3 * m, len(vertices)))
    projectors = e @ pinv
    return g, projectors


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """The undirected edges `(e,2)` of a triangle mesh, each once, smaller index first, in lexicographic order."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    n = int(edges.max()) + 1 if len(edges) else 1
    key = np.sort(edges[:, 0].astype(np.int64) * n + edges[:, 1])  # one integer per edge: a 1-D sort
    # not np.unique: NumPy 2's hashes first, 5x slower than the sort on a mesh's edge keys (73 against 15 ms)
    key = key[np.r_[True, key[1:] != key[:-1]]]
    return np.stack([key // n, key % n], axis=1)


def boundary_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges `(b,2)` (smaller index first) that only one face uses, the rims of a mesh's openings, and the
    index `(b,)` of that face."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    n = int(edges.max()) + 1 if len(edges) else 1
    order = np.argsort(edges[:, 0].astype(np.int64) * n + edges[:, 1], kind="stable")  # a sort, as `unique_edges`
    key = edges[order, 0].astype(np.int64) * n + edges[order, 1]
    change = np.flatnonzero(np.r_[True, key[1:] != key[:-1], True])
    once = order[change[:-1][np.diff(change) == 1]]
    return edges[once], np.tile(np.arange(len(faces)), 3)[once]


def vertex_components(faces: np.ndarray, n: int) -> np.ndarray:
    """Connected-component label `(n,)` of every vertex (an unreferenced vertex is a component of its own)."""
    from scipy.sparse.csgraph import connected_components

    adj = sp.coo_matrix((np.ones(3 * len(faces)), (faces.ravel(), np.roll(faces, 1, axis=1).ravel())), shape=(n, n))
    return connected_components(adj, directed=False)[1]


def polar_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation `(3,3)` nearest a 3x3 matrix (its polar factor, reflection removed): of a linear map, the
    turn it makes; of a cross-covariance ``Σ bᵢ aᵢᵀ``, the Kabsch rotation taking the a's onto the b's."""
    u, _, vt = np.linalg.svd(m)
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def face_adjacency(faces: np.ndarray) -> np.ndarray:
    """Pairs `(p,2)` of faces sharing an edge (every pair of faces around an edge, so non-manifold edges too)."""
    m = len(faces)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(m), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    edges, owner = edges[order], owner[order]
    same = (edges[1:] == edges[:-1]).all(axis=1)
    return np.stack([owner[:-1][same], owner[1:][same]], axis=1)


def smoothness_operator(faces: np.ndarray) -> sp.csr_matrix:
    """D `(3p, 3m)`: ``D @ rows(T)`` stacks ``T_i - T_j`` for adjacent faces, the terms of eq. 10."""
    pairs = face_adjacency(faces)
    p = len(pairs)
    d = sp.csr_matrix(
        (np.r_[np.ones(p), -np.ones(p)], (np.r_[np.arange(p), np.arange(p)], np.r_[pairs[:, 0], pairs[:, 1]])),
        shape=(p, len(faces)),
    )
    return sp.kron(d, sp.identity(3), format="csr")


def local_maps(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray, radius: float = 0.0,
               limits: tuple = (0.25, 4.0)) -> np.ndarray:
    """Per face the linear map `(m,3,3)` taking `rest`'s triangle onto `deformed`'s: ``[e1 e2 ν] ⁻¹`` of eq. 5,
    but with Sumner & Popović's fourth vertex ``ν = n / √|n|`` (n the unnormalised normal), which scales like a
    length, so a uniformly scaled face gives a uniform scale and not a squashed normal.

    The maps are smoothed over `radius` (a length; a registration's tangential slide is noise at the scale of a
    few faces) by one implicit heat step on `deformed`, ``(A + t L) X = A X₀`` with lumped vertex areas A, the
    cotangent Laplacian L and ``t = radius²``: the same surface meshed coarsely or unevenly is smoothed over the
    same distance, not over more of it as a count of neighbour hops would be. Singular values are then clipped
    to `limits` and reflections removed: a folded or collapsed face of the registration would otherwise carry a
    deformation out of all proportion.
    """
    def scaled_frames(v):
        e1, e2 = v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]
        n = np.cross(e1, e2)
        return np.stack([e1, e2, n / np.sqrt(np.linalg.norm(n, axis=1, keepdims=True) + 1e-300)], axis=2)

    a, b = scaled_frames(rest), scaled_frames(deformed)
    ok = np.abs(np.linalg.det(a)) > 1e-300
    maps = np.broadcast_to(np.eye(3), (len(faces), 3, 3)).copy()
    maps[ok] = b[ok] @ np.linalg.inv(a[ok])
    if radius > 0:
        maps = _heat_smoothed(maps, deformed, faces, radius**2)
    # Most maps need neither clip nor flip, and an SVD of each costs more than the rest of this function: a map
    # is kept as it is where its singular values surely lie in `limits`, as σ₁ ≤ ‖M‖_F and, from det = σ₁σ₂σ₃
    # with σ₁σ₂ ≤ ‖M‖_F²/2, σ₃ ≥ 2 det / ‖M‖_F².
    low, high = limits
    norm2 = np.einsum("mij,mij->m", maps, maps)
    det = np.linalg.det(maps)
    mend = ~((det > 0) & (norm2 <= high**2) & (2 * det >= low * norm2))
    u, s, vt = np.linalg.svd(maps[mend])
    u[:, :, 2] *= np.sign(np.linalg.det(u @ vt))[:, None]  # a reflection keeps its size but loses its flip
    maps[mend] = (u * np.clip(s, low, high)[:, None, :]) @ vt
    return maps


def _heat_smoothed(values: np.ndarray, vertices: np.ndarray, faces: np.ndarray, t: float) -> np.ndarray:
    """Per-face values `(m, ...)` after one implicit heat step of time `t` (a length squared) on the vertices."""
    n, m = len(vertices), len(faces)
    share = sp.csr_matrix((np.repeat(face_areas(vertices, faces) / 3, 3), (faces.ravel(), np.repeat(np.arange(m), 3))),
                          shape=(n, m))
    mass = np.asarray(share.sum(axis=1)).ravel()
    floor = 1e-9 * mass.mean()  # a vertex no face uses keeps a well-posed row
    smoothed = Factorised(sp.diags(mass + floor) + t * cotangent_laplacian(vertices, faces)).solve(
        share @ values.reshape(m, -1))
    return smoothed[faces].mean(axis=1).reshape(values.shape)


def mean_curvature(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed mean curvature `(n,)` per vertex (1 / length): ``(L x)·n / 2A``, `L` the cotangent stiffness, `n`
    the vertex normal (`vertex_normals`), `A` a third of the area of the faces around; positive where the surface
    bulges toward its normals (a sphere wound outward: 1 / radius), negative in a crease."""
    area = np.bincount(faces.ravel(), np.repeat(face_areas(vertices, faces) / 3, 3), len(vertices))
    bend = np.einsum("ij,ij->i", cotangent_laplacian(vertices, faces) @ vertices, vertex_normals(vertices, faces))
    return np.divide(bend, 2 * area, out=np.zeros(len(vertices)), where=area > 0)


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """The linear finite-element stiffness matrix `(n,n)`: ``½ (cot α + cot β)`` per edge, positive
    semi-definite on any mesh (a degenerate face adds nothing)."""
    n = len(vertices)
    area2 = 2 * face_areas(vertices, faces)  # |u × w| at every corner of a face
    rows, cols, vals = [], [], []
    for k in range(3):
        a, b, c = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        u, w = vertices[b] - vertices[a], vertices[c] - vertices[a]
        cot = np.divide((u * w).sum(axis=1), area2, out=np.zeros(len(faces)), where=area2 > 0)
        rows += [b, c]
        cols += [c, b]
        vals += [-0.5 * cot, -0.5 * cot]
    off = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    return off - sp.diags(np.asarray(off.sum(axis=1)).ravel())
