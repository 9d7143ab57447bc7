"""The vertices as a mesh file lists them, where a loader had to split or weld them.

A landmark file, `retarget info`, the picker and a rig written back count vertices as the user's file does. Two
kinds of file make the loaded mesh differ from that list: a PLY with texture coordinates per face corner (MeshLab,
photogrammetry), whose vertices are split where one position has two UVs (a seam), and an STL, which lists three
corners a triangle and is welded where corners meet. The split keeps every file vertex at its own index and puts
the extra copies after them; the weld numbers the welded vertices in the order the file first names them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FileVertices:
    """`loaded (n_file,)`: the loaded vertex of each vertex the file lists; `file (n,)`: the file vertex of each
    loaded one (the first of those a weld joined); `faces (m,3)`: the loaded triangles in file vertices."""

    loaded: np.ndarray
    file: np.ndarray
    faces: np.ndarray

    @property
    def n_file(self) -> int:
        return len(self.loaded)

    def to_file(self, vertex: np.ndarray) -> np.ndarray:
        """Loaded vertex indices `(k,)` as the file numbers them (-1, a landmark on no vertex, stays -1)."""
        vertex = np.asarray(vertex)
        return np.where(vertex >= 0, self.file[np.maximum(vertex, 0)], -1)


def split_at_seams(faces: np.ndarray, corner_uv: np.ndarray, n_file: int) -> tuple[np.ndarray, np.ndarray,
                                                                                      FileVertices | None]:
    """Faces `(m,3)` over `n_file` vertices with a UV per corner `(m,3,2)`: the faces `(m,3)` over vertices made
    one per (vertex, UV) pair, each vertex's UV `(n,2)`, and how they stand to the file's (None where no vertex
    has two UVs). File vertex i stays vertex i (with one of its UVs); the copies follow, from n_file on."""
    corners = faces.ravel()
    uv = corner_uv.reshape(-1, 2)
    _, uv_id = np.unique(uv, axis=0, return_inverse=True)
    pairs, first, inverse = np.unique(corners * (int(uv_id.max()) + 1) + uv_id.ravel(), return_index=True,
                                      return_inverse=True)
    vertex = corners[first]  # pairs sorted by vertex, then UV
    extra = np.r_[False, vertex[1:] == vertex[:-1]]
    index = vertex.copy()
    index[extra] = n_file + np.arange(int(extra.sum()))
    new_faces = index[inverse.ravel()].reshape(-1, 3)
    file = np.r_[np.arange(n_file), vertex[extra]]
    vertex_uv = np.zeros((len(file), 2))
    vertex_uv[new_faces.ravel()] = uv  # one UV a (vertex, UV) pair
    if not extra.any():
        return faces, vertex_uv, None
    return new_faces, vertex_uv, FileVertices(np.arange(n_file), file, faces)


def weld_corners(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, FileVertices]:
    """A triangle soup (`vertices (n_file,3)` three a face, as an STL lists them) welded where corners have the
    same position: vertices `(n,3)` in the order the file first names them, faces `(m,3)`, and the map."""
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    loaded = rank[inverse.ravel()]
    return vertices[first[order]], loaded[faces], FileVertices(loaded, first[order], faces)
