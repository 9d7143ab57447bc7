"""Mesh files in (OBJ, PLY, OFF, STL, GLB/glTF through trimesh), vertex order kept, and a clean-up report.

Nothing is repaired silently: vertices are neither merged nor reordered, polygons are triangulated, and
`cleanup_report` says what a mesh has wrong so the user can decide. Two formats cannot be used as their files list
them, and the model says how its vertices stand to the file's (`BlendshapeModel.file_vertices`): a PLY with
texture coordinates per face corner is split where a vertex has two (the file's vertices keep their numbers, the
copies follow), and an STL is welded where its triangles' corners meet.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.file_vertices import split_at_seams, weld_corners
from rgbd_retarget.keyshapes.method.cores import Beside
from rgbd_retarget.keyshapes.model import BlendshapeModel

from .textures import texture_atlas

GLTF_SUFFIXES = (".glb", ".gltf", ".vrm")
MESH_SUFFIXES = {".obj", ".ply", ".off", ".stl", *GLTF_SUFFIXES}
BESIDE_FROM_BYTES = 8 << 20


def load_mesh(path) -> BlendshapeModel:
    """A mesh file as a `BlendshapeModel` with no key shapes.

    Several objects in one file become labelled parts (`part_names`, `vertex_part`). UVs, vertex colours and a
    base-colour texture are kept where the file has them. Raises `InputError` on anything unreadable.
    """
    return read_mesh(path)[0]


def read_mesh(path) -> tuple[BlendshapeModel, dict]:
    """`load_mesh`'s model and its `cleanup_report`, which checking it made (a second costs as much again)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; check the path")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: not a mesh file; use one of {', '.join(sorted(MESH_SUFFIXES))}")
    if path.suffix.lower() in GLTF_SUFFIXES:  # read as the scene its own tools show (skins posed)
        from .gltf_document import Document, scene_model

        model = scene_model(Document.load(path))[0]
        model.deltas, model.names = np.zeros((0, model.n_vertices, 3)), []
        return model, check_model(model, path)
    suffix = path.suffix.lower()
    # a PLY's vertices as the file has them (trimesh would split them at texture seams itself, renumbered)
    options = {"fix_texture": False} if suffix == ".ply" else {}
    # an OBJ's face indices are checked beside trimesh's parse where the file is big enough to pay for the fork
    # (a 714k-vertex scan: 0.6 s of the 2 s)
    obj = suffix == ".obj"
    with Beside(lambda: check_obj_indices(path) if obj else None,
                fork=obj and path.stat().st_size > BESIDE_FROM_BYTES) as indices:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                loaded = trimesh.load(str(path), process=False, maintain_order=True, **options)
        except Exception as exc:  # trimesh raises many kinds on malformed files
            indices.result()  # where the check finds the fault, it says it more exactly
            raise InputError(f"{path}: cannot read as a mesh ({exc.__class__.__name__}: {exc})"[:300]) from None
        indices.result()
    meshes = _meshes_of(loaded)
    if not meshes or sum(len(m.faces) for _, m in meshes) == 0:
        raise InputError(f"{path}: the file holds no triangles; is it an empty or point-cloud file?")
    for _, mesh in meshes:
        check_faces(np.asarray(mesh.vertices), np.asarray(mesh.faces), str(path), shape=False)
    model = _merge(meshes)
    if suffix == ".ply":
        model = _split_at_seams(model, _corner_uv(loaded))
    elif suffix == ".stl":
        model = _welded(model)
    return model, check_model(model, path)


def check_model(model: BlendshapeModel, path, shape: bool = True) -> dict | None:
    """Refuse `model` in one line where a vertex is not finite or the faces are unusable (`check_faces`); its
    clean-up report where `shape` asked for one."""
    if not np.isfinite(model.neutral).all():
        bad = int(np.argmax(~np.isfinite(model.neutral).all(axis=1)))
        raise InputError(f"{path}: vertex {bad} has a NaN or infinite coordinate; fix the mesh")
    return check_faces(model.neutral, model.faces, str(path), shape)


def check_obj_indices(path) -> None:
    """Refuse an OBJ whose faces name vertex 0 or a vertex past the end (OBJ counts from 1; negative indices
    count back from the last vertex). trimesh would read 0 as vertex 1 and say nothing.

    The corners are read all at once where every corner has the first's form (`1`, `1/2`, `1//3`, `1/2/3`); only
    a file that fails that or the check is read a line at a time, to say where."""
    data = Path(path).read_bytes()
    n = sum(data.count(b"\n" + start) + data.startswith(start) for start in (b"v ", b"v\t"))
    corners = _vertex_of_corners(b" ".join(_FACE_BODY.findall(data)).strip())
    if corners is not None and not ((corners == 0) | (corners > n) | (corners < -n)).any():
        return
    for line_no, line in enumerate(data.splitlines(), start=1):
        if not line.startswith(b"f ") and not line.startswith(b"f\t"):
            continue
        for token in line.split()[1:]:
            try:
                i = int(token.split(b"/")[0])
            except ValueError:
                raise InputError(f"{path}:{line_no}: face corner {token.decode(errors='replace')!r} is not a vertex "
                                 "index; fix the file") from None
            if i == 0 or i > n or i < -n:
                raise InputError(f"{path}:{line_no}: face uses vertex {i}, but OBJ vertices count from 1 to {n}; "
                                 "the exporter wrote 0-based or out-of-range indices")


def _vertex_of_corners(corners: bytes) -> np.ndarray | None:
    """The vertex index of every corner in `corners` (the face lines' corners, space-separated), or None where
    the corners do not all have the first one's form or are not all integers."""
    tokens = corners.count(b" ") + 1 if b"  " not in corners and b"\t" not in corners else len(corners.split())
    first = corners.split(maxsplit=1)[0] if corners else b""
    slashes, empty = first.count(b"/"), first.count(b"//")
    if corners.count(b"/") != tokens * slashes or corners.count(b"//") != tokens * empty:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns, and stops, at the first token that is not an integer
        try:
            numbers = np.fromstring(corners.replace(b"/", b" "), dtype=np.int64, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    fields = slashes + 1 - empty
    return numbers[::fields] if len(numbers) == tokens * fields else None


def check_faces(vertices: np.ndarray, faces: np.ndarray, where: str, shape: bool = True) -> dict | None:
    """Refuse faces that name missing vertices and, with `shape`, meshes whose every face has zero area and
    triangle soups (no two faces share a vertex: nothing can be smooth across them); with `shape`, the mesh's
    `cleanup_report`."""
    n = len(vertices)
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        bad = int(faces.max() if faces.max() >= n else faces.min())
        raise InputError(f"{where}: a face uses vertex {bad}, but the mesh has vertices 0..{n - 1}; fix the file")
    if not shape:
        return None
    report = cleanup_report(vertices, faces)
    if report["degenerate_faces"] == report["faces"]:
        raise InputError(f"{where}: every face has zero area (all corners on a line or a point); "
                         "check the file's units and export")
    if report["faces"] >= 4 and report["components"] >= 0.9 * report["faces"]:
        raise InputError(f"{where}: a triangle soup ({report['components']} separate pieces in {report['faces']} "
                         "faces); merge duplicate vertices (e.g. Blender: Merge by Distance) and export again")
    return report


def _meshes_of(loaded):
    """(name, Trimesh) pairs with scene transforms applied."""
    import trimesh

    if isinstance(loaded, trimesh.Trimesh):
        return [("mesh", loaded)]
    if isinstance(loaded, trimesh.Scene):
        out = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry[geom_name]
            if not isinstance(geom, trimesh.Trimesh):
                continue
            if not np.allclose(transform, np.eye(4)):
                geom = geom.copy()
                geom.apply_transform(transform)
            out.append((str(node), geom))
        return out
    return []


def _corner_uv(loaded) -> np.ndarray | None:
    """A PLY's texture coordinates per face corner `(m,3,2)` (MeshLab's `property list uchar float texcoord`),
    from the elements trimesh keeps as it read them; None where the file has none or not one per corner."""
    faces = getattr(loaded, "metadata", {}).get("_ply_raw", {}).get("face", {}).get("data", {})
    texcoord = faces.get("texcoord") if isinstance(faces, dict) else None
    if not isinstance(texcoord, np.ndarray) or texcoord.ndim != 2 or texcoord.shape != (len(loaded.faces), 6):
        return None
    return texcoord.astype(np.float64).reshape(-1, 3, 2)


def _split_at_seams(model: BlendshapeModel, corner_uv: np.ndarray | None) -> BlendshapeModel:
    """`model` with a vertex per (vertex, UV) pair of `corner_uv`, the file's vertices first (`split_at_seams`)."""
    if corner_uv is None:
        return model
    faces, uv, fv = split_at_seams(model.faces, corner_uv, model.n_vertices)
    if fv is None:
        model.uv = uv
        return model
    return BlendshapeModel(model.neutral[fv.file], faces, uv=uv, texture=model.texture,
                           colors=None if model.colors is None else model.colors[fv.file],
                           part_names=model.part_names, vertex_part=model.vertex_part[fv.file], file_vertices=fv)


def _welded(model: BlendshapeModel) -> BlendshapeModel:
    """An STL's triangle soup welded where corners meet (`weld_corners`)."""
    vertices, faces, fv = weld_corners(model.neutral, model.faces)
    return BlendshapeModel(vertices, faces, colors=None if model.colors is None else model.colors[fv.file],
                           part_names=model.part_names, vertex_part=model.vertex_part[fv.file], file_vertices=fv)


def _merge(meshes) -> BlendshapeModel:
    """One model from several parts.

    trimesh splits an OBJ by material and, with `maintain_order`, gives every part the file's vertex list up to
    the highest index it uses: then the parts are prefixes of one vertex array and are merged by index, which
    keeps the file's vertex order exactly. Otherwise parts are stacked.
    """
    longest = max(meshes, key=lambda nm: len(nm[1].vertices))[1]
    shared = all(
        np.array_equal(m.vertices, longest.vertices[: len(m.vertices)]) for _, m in meshes
    ) and len(meshes) > 1
    if len(meshes) == 1 or shared:
        vertices = np.asarray(longest.vertices, dtype=np.float64)
        faces = np.concatenate([np.asarray(m.faces) for _, m in meshes])
        offsets = [0] * len(meshes)
    else:
        sizes = [len(m.vertices) for _, m in meshes]
        offsets = np.r_[0, np.cumsum(sizes)[:-1]].tolist()
        vertices = np.concatenate([np.asarray(m.vertices, dtype=np.float64) for _, m in meshes])
        faces = np.concatenate([np.asarray(m.faces) + o for (_, m), o in zip(meshes, offsets)])
    n = len(vertices)
    part_names = [name for name, _ in meshes]
    vertex_part = np.zeros(n, dtype=np.int16)
    for k, ((_, m), o) in enumerate(zip(meshes, offsets)):
        vertex_part[np.asarray(m.faces).ravel() + o] = k
    uv = _gather(meshes, offsets, n, _uv_of, 2)
    colors = _gather(meshes, offsets, n, _colors_of, 4)
    texture, uv = texture_atlas([_texture_of(m) for _, m in meshes], [np.asarray(m.faces).ravel() + o
                                                                 for (_, m), o in zip(meshes, offsets)], uv)
    return BlendshapeModel(
        vertices, faces, uv=uv, colors=None if colors is None else colors.astype(np.uint8), texture=texture,
        part_names=part_names, vertex_part=vertex_part,
    )


def _gather(meshes, offsets, n, getter, width):
    arrays = [getter(m) for _, m in meshes]
    if all(a is None for a in arrays):
        return None
    out = np.zeros((n, width))
    for (_, m), a, o in zip(meshes, arrays, offsets):
        if a is not None:
            out[o: o + len(a)] = a[:, :width]
    return out


def _uv_of(mesh):
    uv = getattr(mesh.visual, "uv", None)
    return None if uv is None or len(uv) != len(mesh.vertices) else np.asarray(uv, dtype=np.float64)


def _colors_of(mesh):
    if getattr(mesh.visual, "kind", None) != "vertex":
        return None
    return np.asarray(mesh.visual.vertex_colors, dtype=np.float64)


def _texture_of(mesh):
    material = getattr(mesh.visual, "material", None)
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    return None if image is None else np.asarray(image.convert("RGBA"))


_VERTEX_LINE = re.compile(rb"^v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.MULTILINE)
_FACE_LINE = re.compile(rb"^f[ \t]", re.MULTILINE)
_FACE_BODY = re.compile(rb"^f[ \t]+([^\r\n]*)", re.MULTILINE)


def read_obj_positions(path) -> tuple[np.ndarray, int]:
    """Vertex positions `(n,3)` and the polygon count of an OBJ, and nothing else.

    Key-shape files repeat the neutral's topology; reading only their `v` lines is ~10x faster than a full parse.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    rows = _VERTEX_LINE.findall(data)
    try:
        positions = np.array(rows, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise InputError(f"{path}: a vertex line does not hold three numbers") from None
    if not np.isfinite(positions).all():
        bad = int(np.argmax(~np.isfinite(positions).all(axis=1)))
        raise InputError(f"{path}: vertex {bad} has a NaN or infinite coordinate; fix the mesh")
    return positions, len(_FACE_LINE.findall(data))


def count_polygons(path) -> int:
    """Polygon count of an OBJ (its `f` lines), the topology check for key-shape files."""
    return len(_FACE_LINE.findall(Path(path).read_bytes()))


def cleanup_report(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """What is wrong with a mesh, counted, not fixed: degenerate faces (zero area or repeated corners),
    unreferenced vertices, non-manifold edges (more than two faces), boundary edges, connected components."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    v, f = np.asarray(vertices), np.asarray(faces)
    n = len(v)
    # the edges summed in place and the index arrays scipy keeps (int32) made once: a 714k scan's report is
    # mostly memory first touched (0.35 -> 0.27 s, ad hoc)
    e1 = v[f[:, 1]]
    e1 -= v[f[:, 0]]
    e2 = v[f[:, 2]]
    e2 -= v[f[:, 0]]
    normal = np.cross(e1, e2)
    del e1, e2
    scale = np.ptp(v, axis=0).max() if n else 1.0
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | (np.einsum("ij,ij->i", normal, normal) <= (1e-12 * scale) ** 4)
    referenced = np.zeros(n, dtype=bool)
    referenced[f.ravel()] = True
    index = np.int32 if n < 2**31 else np.int64
    a, b = f.astype(index).ravel(), f[:, [1, 2, 0]].astype(index).ravel()
    # one sparse matrix of the edges is both the count of faces at each edge (duplicates summed) and the graph
    adjacency = sp.csr_matrix((np.ones(len(a), np.int32), (np.minimum(a, b), np.maximum(a, b))), shape=(n, n))
    counts = adjacency.data
    _, labels = connected_components(adjacency, directed=False)
    used_components = len(np.unique(labels[referenced])) if referenced.any() else 0
    return {
        "vertices": int(n),
        "faces": int(len(f)),
        "degenerate_faces": int(degenerate.sum()),
        "unreferenced_vertices": int((~referenced).sum()),
        "non_manifold_edges": int((counts > 2).sum()),
        "boundary_edges": int((counts == 1).sum()),
        "components": int(used_components),
    }
