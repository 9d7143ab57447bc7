"""A lighter stand-in for a big avatar (issue 33): the face's skin decimated to the resolution the method needs,
solved there, and the answer carried back to every vertex of the user's mesh.

The key-shape method's cost grows faster than the mesh (a registration's closest points and four
factorisations, the correspondences, a transfer matrix with nine unknowns' worth of fill per vertex), while what
it computes, a smooth displacement field per shape, has the detail of the source (ICT's 26.9k vertices), not of
the avatar. So a skin of more than `Options.proxy` vertices is decimated to about that many (quadric error edge
collapses, which keep the topology: the lips and lids keep their openings), the four steps run on it, and each of the
user's vertices takes the displacement of its closest *valid* point on the proxy (normals within 90°, so an
upper lip does not take the lower lip's motion where the two touch): ``Δ_v = Σ_j b_vj Δ_proxy[f_v, j]``, one
sparse matrix of three non-zeros a row applied to every shape. The user's fine detail rides on the field
unchanged (it is displaced, not re-solved); every seam, UV and part stays the user's.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from rgbd_retarget.keyshapes.landmarks import dlib

from .closest import Surface, barycentric
from .gradients import face_areas, vertex_normals
from .slabs import decimated_in_slabs

NEAR = 0.3  # spans of the outer eye corners: the skin within this of a landmark reaches open3d at full resolution


def decimated(vertices: np.ndarray, faces: np.ndarray, n: int, landmarks: np.ndarray | None = None, cores: int = 1
              ) -> tuple[np.ndarray, np.ndarray]:
    """A mesh of about `n` vertices `(p,3)`, faces `(q,3)`, approximating `(vertices, faces)` by quadric error
    edge collapses (open3d), which keep the mesh's topology: an opening stays open (vertex clustering would weld
    touching lips). Given the 51 `landmarks` `(51,3)`, the skin farther than `NEAR` outer-eye-corner spans from
    every landmark is first brought to the proxy's density by meshoptimizer (`far_first`), twenty times faster
    than open3d; the face's features reach open3d at full resolution, in slabs across x (left to right in the
    source's frame, so that each has its share of the face) shared over `cores` processes (`slabs.py`)."""
    if landmarks is not None:
        faces = far_first(vertices, faces, n, landmarks)
        used, faces = np.unique(faces, return_inverse=True)
        vertices, faces = vertices[used], faces.reshape(-1, 3)
    v, f = decimated_in_slabs(vertices, faces, len(faces) * n / len(vertices), cores)
    area = face_areas(v, f)
    f = f[area > 1e-4 * np.median(area)]  # collapses leave a few slivers, which carry nothing and break solves
    used, f = np.unique(f, return_inverse=True)
    return v[used], f.reshape(-1, 3)


def far_first(vertices: np.ndarray, faces: np.ndarray, n: int, landmarks: np.ndarray) -> np.ndarray:
    """`faces` `(m,3)` with those that have a corner far from the face (farther than `NEAR` spans of the outer
    eye corners, dlib 36 to 45, from every landmark) decimated to the density of a mesh of `n` vertices by
    meshoptimizer, the border of that region locked, so it meets the faces near the face where it did. Its
    collapses keep the vertices where they are (no new positions), and so they index `vertices` still.

    Why not everywhere: before open3d's pass, the whole skin brought to eight times the proxy's density by
    meshoptimizer made the proxy's error against the truth 14-41 % larger, by Fast Quadric Mesh Simplification
    45 % (FQMR places a collapse at its quadric's optimum, an ill-conditioned solve on a nearly flat patch: it
    left vertices centimetres off the surface); far from the face, where the key shapes hardly move the skin,
    nothing was lost (ICT identity 2 subdivided, ad hoc; `benchmarks/bench_scale.py` measures the kept way)."""
    import meshoptimizer

    span = np.linalg.norm(landmarks[dlib(36)] - landmarks[dlib(45)])
    near = cKDTree(landmarks).query(vertices)[0] < NEAR * span
    far = ~near[faces].all(axis=1)
    if not far.any():
        return faces
    used, local = np.unique(faces[far], return_inverse=True)
    local = np.ascontiguousarray(local.ravel(), dtype=np.uint32)  # the bindings check nothing: flat, as C wants
    out = np.zeros_like(local)
    kept = meshoptimizer.simplify(out, local, np.ascontiguousarray(vertices[used], np.float32), target_error=1.0,
                                  target_index_count=3 * max(1, int(far.sum() * n / len(vertices))),
                                  options=meshoptimizer.SIMPLIFY_LOCK_BORDER)
    return np.concatenate([faces[~far], used[out[:kept].reshape(-1, 3).astype(np.int64)]])


def carry_matrix(proxy_vertices: np.ndarray, proxy_faces: np.ndarray, vertices: np.ndarray,
                 faces: np.ndarray) -> sp.csr_matrix:
    """`(n, p)` sparse W with ``W @ Δ_proxy = Δ``: each of the `n` vertices on its closest valid proxy point
    (normals within 90°; the plain closest point where none is near), by barycentric weights."""
    surface = Surface(proxy_vertices, proxy_faces)
    q, face, valid = surface.closest_valid(vertices, vertex_normals(vertices, faces))
    if not valid.all():
        q[~valid], face[~valid] = surface.closest(vertices[~valid])
    bary = barycentric(q, proxy_vertices[proxy_faces[face]])
    rows = np.repeat(np.arange(len(vertices)), 3)
    return sp.csr_matrix((bary.ravel(), (rows, proxy_faces[face].ravel())), shape=(len(vertices),
                                                                                   len(proxy_vertices)))
