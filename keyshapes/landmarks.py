"""The 51-point landmark scheme (dlib / Multi-PIE points 17-67) and landmark files.

A landmark is a vertex index or a surface point (face, barycentric). Files:
JSON ``{"scheme": "dlib51", "points": [{"vertex": i} | {"face": f, "bary": [a, b, c]}, ...]}``, or plain text of
51 whitespace-separated vertex indices in dlib order 17-67 (the original authors' tool). A *partial* file (the
points a user gives `retarget landmarks fit`) has ``null`` for each point not given.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError

N_LANDMARKS = 51
FIRST_DLIB = 17  # scheme index i is dlib point i + 17

# The paper's six parts (section 4.3.2), as indices into the 51 points.
PARTS = {
    "brow_right": np.arange(17, 22) - FIRST_DLIB,
    "brow_left": np.arange(22, 27) - FIRST_DLIB,
    "nose": np.arange(27, 36) - FIRST_DLIB,
    "eye_right": np.arange(36, 42) - FIRST_DLIB,
    "eye_left": np.arange(42, 48) - FIRST_DLIB,
    "mouth": np.arange(48, 68) - FIRST_DLIB,
}

_NAMES = (
    [f"right brow {i + 1} (outer to inner)" for i in range(5)]
    + [f"left brow {i + 1} (inner to outer)" for i in range(5)]
    + [f"nose bridge {i + 1} (top to tip)" for i in range(4)]
    + ["nostril right outer", "nostril right", "nose bottom centre", "nostril left", "nostril left outer"]
    + ["right eye outer corner", "right eye upper outer", "right eye upper inner", "right eye inner corner",
       "right eye lower inner", "right eye lower outer"]
    + ["left eye inner corner", "left eye upper inner", "left eye upper outer", "left eye outer corner",
       "left eye lower outer", "left eye lower inner"]
    + ["mouth right corner"] + [f"upper lip outer {i}" for i in range(1, 6)] + ["mouth left corner"]
    + [f"lower lip outer {i}" for i in range(1, 6)]
    + ["inner lip right corner"] + [f"upper lip inner {i}" for i in range(1, 4)] + ["inner lip left corner"]
    + [f"lower lip inner {i}" for i in range(1, 4)]
)
NAMES = tuple(f"{n} (dlib {i + FIRST_DLIB})" for i, n in enumerate(_NAMES))


def dlib(i: int) -> int:
    """Scheme index of dlib/Multi-PIE point `i` (17..67)."""
    return i - FIRST_DLIB


@dataclass
class Landmarks:
    """51 surface points: `face (51,)`, `bary (51,3)`, and `vertex (51,)` (the vertex index, or -1 for a
    barycentric point) so that vertex landmarks are written back as vertices."""

    face: np.ndarray
    bary: np.ndarray
    vertex: np.ndarray

    @property
    def given(self) -> np.ndarray:
        """`(51,)` bool: the points a partial file gives (a point not given has face -1)."""
        return self.face >= 0

    def only(self, keep) -> "Landmarks":
        """A partial copy giving only the points `keep` (indices into the 51): the others not given."""
        out = Landmarks(self.face.copy(), self.bary.copy(), self.vertex.copy())
        rest = np.setdiff1d(np.arange(len(self.face)), keep)
        out.face[rest], out.vertex[rest] = -1, -1
        return out

    @staticmethod
    def from_vertices(indices, faces: np.ndarray) -> "Landmarks":
        """Vertex landmarks; each gets one face that contains it, with a one-hot barycentric."""
        indices = np.asarray(indices, dtype=np.int64)
        faces = np.asarray(faces)
        corner_face = np.full(int(faces.max()) + 1 if faces.size else 0, -1, dtype=np.int64)
        corner_slot = np.zeros_like(corner_face)
        for slot in range(3):
            corner_face[faces[:, slot]] = np.arange(len(faces))
            corner_slot[faces[:, slot]] = slot
        if (indices >= len(corner_face)).any() or (corner_face[indices] < 0).any():
            bad = indices[(indices >= len(corner_face)) | (corner_face[np.minimum(indices, len(corner_face) - 1)] < 0)]
            raise InputError(f"landmark vertex {int(bad[0])} belongs to no face of the mesh; pick a surface vertex")
        bary = np.zeros((len(indices), 3))
        bary[np.arange(len(indices)), corner_slot[indices]] = 1.0
        return Landmarks(corner_face[indices], bary, indices.copy())

    def positions(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """The points `(51,3)` on a mesh with this topology."""
        return np.einsum("ij,ijk->ik", self.bary, vertices[faces[self.face]])

    def matrix(self, faces: np.ndarray, n_vertices: int):
        """Sparse `(51, n)` matrix L with ``L @ V = positions``."""
        import scipy.sparse as sp

        rows = np.repeat(np.arange(len(self.face)), 3)
        return sp.csr_matrix((self.bary.ravel(), (rows, faces[self.face].ravel())), shape=(len(self.face), n_vertices))

    def validate(self, n_vertices: int, n_faces: int, where: str = "landmarks", partial: bool = False) -> None:
        """Refuse points off the mesh or two on one point; `partial`: points not given (face -1) are let be."""
        if len(self.face) != N_LANDMARKS:
            raise InputError(f"{where}: expected {N_LANDMARKS} landmarks (dlib points 17-67), found {len(self.face)}")
        off = (self.face >= n_faces) | (self.face < (-1 if partial else 0))
        if off.any():
            i = int(np.argmax(off))
            raise InputError(f"{where}: landmark {NAMES[i]} names face {int(self.face[i])}, but the mesh has "
                             f"{n_faces} faces; place it on the mesh")
        if (self.vertex >= n_vertices).any():
            i = int(np.argmax(self.vertex >= n_vertices))
            raise InputError(f"{where}: landmark {NAMES[i]} names vertex {int(self.vertex[i])}, out of range (the "
                             f"mesh has {n_vertices} vertices); place it on the mesh")
        given = self.given
        bary = self.bary[given]
        if not np.isfinite(bary).all() or (bary < -1e-6).any() or np.abs(bary.sum(1) - 1).max(initial=0) > 1e-4:
            raise InputError(f"{where}: barycentric coordinates must be >= 0 and sum to 1")
        for i, j in _same_points(self):
            at = f"vertex {int(self.vertex[i])}" if self.vertex[i] >= 0 else f"face {int(self.face[i])}"
            raise InputError(f"{where}: landmarks {NAMES[i]} and {NAMES[j]} are the same point of the mesh "
                             f"({at}); each landmark needs its own point")

    def to_json(self, file_vertices=None, confidence=None) -> dict:
        """The landmark file's document; with `file_vertices` (a `FileVertices`), vertices as the mesh's file
        numbers them; with `confidence` `(51,)`, each point's (how sure a placement is of it, in [0, 1])."""
        vertex = self.vertex if file_vertices is None else file_vertices.to_file(self.vertex)
        points = [
            {"vertex": int(v)} if v >= 0 else {"face": int(f), "bary": [float(x) for x in b]}
            for v, f, b in zip(vertex, self.face, self.bary)
        ]
        if confidence is not None:
            for p, c in zip(points, confidence):
                p["confidence"] = round(float(c), 3)
        return {"scheme": "dlib51", "points": points}


def _same_points(marks: "Landmarks"):
    """Pairs `(i, j)` of given landmarks that name one point of the mesh: one vertex, or one face with the same
    barycentric coordinates."""
    seen = {}
    for i in np.flatnonzero(marks.given):
        key = ("v", int(marks.vertex[i])) if marks.vertex[i] >= 0 else \
            ("f", int(marks.face[i]), *np.round(marks.bary[i], 6))
        if key in seen:
            yield seen[key], int(i)
        seen.setdefault(key, int(i))


def parse_landmarks(text: str, faces: np.ndarray, where: str, file_vertices=None, partial: bool = False) -> Landmarks:
    """Landmarks from the text of a JSON or plain-text landmark file (see module docstring). Its vertex indices
    count the mesh file's vertices: `file_vertices` (a `FileVertices`) where the loaded mesh's differ. `partial`:
    ``null`` entries are points not given (face -1, `Landmarks.given`)."""
    stripped = text.strip()
    if stripped.startswith("{"):
        try:
            doc = json.loads(stripped)
            points = doc["points"]
            if doc.get("scheme", "dlib51") != "dlib51":
                raise InputError(f"{where}: scheme {doc['scheme']!r} is not supported; use \"dlib51\"")
            vertex, face, bary, vertex_only = [], [], [], []
            for p in points:
                if p is None and not partial:
                    raise InputError(f"{where}: {NAMES[len(vertex)]} is null (not placed); place the rest with "
                                     "'retarget landmarks fit AVATAR --given FILE'")
                if p is None:
                    vertex.append(-1)
                    face.append(-1)
                    bary.append([1.0, 0.0, 0.0])
                elif "vertex" in p:
                    vertex_only.append(len(vertex))
                    vertex.append(int(p["vertex"]))
                    face.append(-1)
                    bary.append([1.0, 0.0, 0.0])
                else:
                    vertex.append(-1)
                    face.append(int(p["face"]))
                    bary.append([float(x) for x in p["bary"]])
                    if len(bary[-1]) != 3:
                        raise InputError(f"{where}: 'bary' needs three numbers")
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{where}: not a landmark file ({exc}); expected {{\"scheme\": \"dlib51\", \"points\": [...]}}") from None
        vertex = np.asarray(vertex, dtype=np.int64)
        face = np.asarray(face, dtype=np.int64)
        bary = np.asarray(bary, dtype=np.float64).reshape(-1, 3)
        if len(vertex) != N_LANDMARKS:
            raise InputError(f"{where}: expected {N_LANDMARKS} landmarks (dlib points 17-67), found {len(vertex)}")
        if vertex_only:
            idx = _loaded_vertices(vertex[vertex_only], faces, where, file_vertices)
            vertex[vertex_only] = idx
            from_v = Landmarks.from_vertices(idx, faces)
            face[vertex_only] = from_v.face
            bary[vertex_only] = from_v.bary
        return Landmarks(face, bary, vertex)
    try:
        idx = np.array([int(t) for t in stripped.split()], dtype=np.int64)
    except ValueError:
        raise InputError(f"{where}: plain landmark files hold {N_LANDMARKS} whitespace-separated vertex indices") from None
    if len(idx) != N_LANDMARKS:
        raise InputError(f"{where}: expected {N_LANDMARKS} landmarks (dlib points 17-67), found {len(idx)}")
    return Landmarks.from_vertices(_loaded_vertices(idx, faces, where, file_vertices), faces)


def _loaded_vertices(idx: np.ndarray, faces: np.ndarray, where: str, file_vertices=None) -> np.ndarray:
    """The file's vertex indices `idx` as the loaded mesh's, refused where out of the file's range (duplicates
    are `Landmarks.validate`'s to refuse)."""
    n = (int(faces.max()) + 1 if faces.size else 0) if file_vertices is None else file_vertices.n_file
    bad = (idx < 0) | (idx >= n)
    if bad.any():
        raise InputError(f"{where}: landmark {int(np.argmax(bad))} is vertex {int(idx[bad][0])}, out of range 0..{n - 1}")
    return idx if file_vertices is None else file_vertices.loaded[idx]


def load_landmarks(path, faces: np.ndarray, n_vertices: int, file_vertices=None, partial: bool = False) -> Landmarks:
    """Read and validate a landmark file for a mesh with `faces` and `n_vertices`; `file_vertices`: how the
    mesh's vertices stand to its file's, whose numbers the landmark file uses (`BlendshapeModel.file_vertices`).
    `partial`: the file may leave points out (``null``); those given are validated."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read landmark file ({exc.__class__.__name__}); check the path") from None
    marks = parse_landmarks(text, np.asarray(faces), str(path), file_vertices, partial)
    marks.validate(n_vertices, len(faces), str(path), partial)
    return marks


def save_landmarks(path, landmarks: Landmarks, file_vertices=None, confidence=None) -> None:
    """Write landmarks as JSON (atomically), vertices numbered as the mesh's file does (`file_vertices`), each
    with its `confidence` where given."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(landmarks.to_json(file_vertices, confidence), indent=1) + "\n")
