"""Open3D's quadric decimation of a big mesh in slabs, side by side on the cores there are, the slabs' seams
stitched back (issue 48).

Open3D's pass costs more than in proportion to its size: the 714k avatar's face, 697k triangles, takes 5.2 s whole
and 0.74 s a quarter (ad hoc), so slabs pay on one core and two cores halve that again. Each slab is decimated to
a little more than its share of the target (`SLACK`). A border costs open3d more to collapse, so the two sides of a
cut keep most of its vertices, to the bit (80 % at 178.7k vertices, ad hoc), and collapse or move the rest along
it, each its own way. `stitch` welds what both kept and, between two such vertices, makes the two sides' runs along
the cut one row of vertices (a vertex of one side put into the other's edge that spans it, by the fraction of each
run's own length): the slabs meet edge to edge, with no crack. A last pass over the stitched mesh (a fifth of the
collapses) takes it to the target and thins the seams' denser rows.

Slabs are few (`SLAB_FACES`) and never so thin that three meet at a vertex (`slabs_of`). A seam left open all the
same (a border edge far from every rim) makes the whole pass run instead: slower, never wrong."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .cores import spread
from .gradients import boundary_edges

SLACK = 1.25  # each slab keeps this many times its share of the target's faces, for the last pass to choose from
SLAB_FACES = 175_000  # faces a slab may have: thinner slabs (six or more across the 714k avatar) left seams open


def quadric(vertices: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's quadric error edge collapses (Garland & Heckbert) down to `target` faces: vertices `(p,3)`, faces
    `(q,3)`; a mesh's openings stay open (the collapses keep its topology)."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    simple = mesh.simplify_quadric_decimation(max(4, int(target)))
    return np.asarray(simple.vertices), np.asarray(simple.triangles).astype(np.int64)


def slab_count(faces: int) -> int:
    """Slabs for a mesh of `faces` faces: each of at most `SLAB_FACES`. Not the cores: on one core or two the same
    slabs are made, and the same proxy (its answer does not depend on the machine)."""
    return max(1, math.ceil(faces / SLAB_FACES))


def slabs_of(vertices: np.ndarray, faces: np.ndarray, axis: int = 0) -> np.ndarray:
    """Each face's slab `(m,)`: `slab_count` slabs across `axis` of equal face counts (by the faces' centres),
    fewer where a vertex would have faces in three of them: where a thin slab pinched to a vertex between its
    neighbours (eight across the 714k avatar's face, whose far skin has faces 2 cm wide), its seams did not close."""
    centre = vertices[faces][:, :, axis].mean(axis=1)
    for k in range(slab_count(len(faces)), 1, -1):
        slab = np.searchsorted(np.quantile(centre, np.linspace(0, 1, k + 1)[1:-1]), centre)
        low, high = _corner_slabs(faces, slab, len(vertices))
        if (high - low).max() <= 1:
            return slab
    return np.zeros(len(faces), dtype=np.int64)


def _corner_slabs(faces: np.ndarray, slab: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest slab `(n,)` of each vertex's faces."""
    low, high = np.full(n, int(slab.max()) + 1), np.full(n, -1)
    np.minimum.at(low, faces.ravel(), np.repeat(slab, 3))
    np.maximum.at(high, faces.ravel(), np.repeat(slab, 3))
    return low, high


def decimated_in_slabs(vertices: np.ndarray, faces: np.ndarray, target: int, cores: int, axis: int = 0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`quadric(vertices, faces, target)` by slabs across `axis` (`slabs_of`), shared over `cores` processes
    (`cores.spread`), stitched (`stitch`) and passed over once more: vertices `(p,3)`, faces `(q,3)`. Where a
    seam stays open all the same, the mesh is decimated whole."""
    slab = slabs_of(vertices, faces, axis)
    k = int(slab.max()) + 1 if len(slab) else 1
    if k == 1:
        return quadric(vertices, faces, target)
    share = SLACK * target / len(faces)

    def decimate(run):
        out = []
        for i in run:
            own = faces[slab == i]
            used, local = np.unique(own, return_inverse=True)
            out.append(quadric(vertices[used], local.reshape(-1, 3), share * len(own)))
        return out

    runs = [list(range(c, k, cores)) for c in range(min(cores, k))]  # every core a slab of each size
    done = spread(decimate, runs)
    pieces = [None] * k
    for run, outs in zip(runs, done):
        for i, out in zip(run, outs):
            pieces[i] = out
    rims, _ = boundary_edges(faces)
    stitched = stitch(pieces, seams(vertices, faces, slab), vertices[rims])
    return quadric(vertices, faces, target) if stitched is None else quadric(*stitched, target)


def seams(vertices: np.ndarray, faces: np.ndarray, slab: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    """The cuts between slabs (`slab` `(m,)`, each face's): for each pair of slabs that meet, the edges `(c,2,3)`
    whose two faces lie one in each."""
    # only faces with a corner in two slabs can have a cut edge: the edge sort runs over a few percent of them
    low, high = _corner_slabs(faces, slab, len(vertices))
    border = np.flatnonzero((low != high)[faces].any(axis=1))
    edges = np.sort(np.concatenate([faces[border][:, [0, 1]], faces[border][:, [1, 2]], faces[border][:, [2, 0]]]),
                    axis=1)
    owner = np.tile(border, 3)
    key = edges[:, 0].astype(np.int64) * len(vertices) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, edges, owner = key[order], edges[order], owner[order]
    pair = np.flatnonzero((key[1:] == key[:-1]) & (slab[owner[1:]] != slab[owner[:-1]]))
    sides = np.sort(np.stack([slab[owner[pair]], slab[owner[pair + 1]]], axis=1), axis=1)
    return {(int(a), int(b)): vertices[edges[pair][(sides[:, 0] == a) & (sides[:, 1] == b)]]
            for a, b in np.unique(sides, axis=0)}


def stitch(pieces: list[tuple[np.ndarray, np.ndarray]], cuts: dict, rims: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray] | None:
    """Decimated slabs `[(vertices, faces)]` made one mesh along the `cuts` (`seams`).

    A slab's border vertex is on a cut with another slab where it is nearer the cut than any of the mesh's own
    rims (`rims`, its border edges' ends `(r,2,3)`) and within half an edge of it (the cut's or its own border's,
    the longer: open3d moves a few off a cut that zigzags over fine edges by up to the zigzag's width). The
    vertices both sides kept where they were (open3d copies them, so to the bit) are welded; between two of them,
    or from one to where the cut meets a rim, each side's border runs along the cut, and the two runs are made one
    row of vertices (`_merged`, by the fraction of each run's own arc length: a cut that zigzags over fine edges
    has no arc length of its own that both sides agree on). None where a seam is left open all the same (a
    border edge farther from every rim than its own length)."""
    offsets = np.cumsum([0] + [len(v) for v, _ in pieces])
    vertices = np.concatenate([v for v, _ in pieces])
    weld = np.arange(len(vertices))
    rims = np.zeros((0, 2, 3)) if rims is None else rims
    matched = []  # (a's run, b's run), both from one place to another along the cut, as a's faces wind it
    for (a, b), segments in cuts.items():
        runs = {i: _runs_along(*pieces[i], segments, rims) for i in (a, b)}
        # the vertices both sides kept, to the bit, by position
        keys = {i: {pieces[i][0][x].tobytes(): x for x in set().union(*runs[i])} for i in (a, b)}
        shared = keys[a].keys() & keys[b].keys()
        for k in shared:
            weld[keys[b][k] + offsets[b]] = keys[a][k] + offsets[a]
        ends = {}
        for i, sign in ((a, 1), (b, -1)):  # b's border runs the other way along the cut: its runs are reversed
            mine = set(keys[i][k] for k in shared)
            for run in _split(runs[i], mine):
                path = [int(x) + int(offsets[i]) for x in (run if sign > 0 else run[::-1])]
                key = tuple(int(weld[p]) if p - int(offsets[i]) in mine else None for p in (path[0], path[-1]))
                ends.setdefault(key, {})[i] = path
        matched += [(both[a], both[b]) for (first, last), both in ends.items()
                    if len(both) == 2 and (first is not None or last is not None)]
    faces = np.concatenate([f + o for (_, f), o in zip(pieces, offsets)])
    faces = _merged(vertices, faces, matched, weld)
    out = weld[faces]
    out = out[(out[:, 0] != out[:, 1]) & (out[:, 1] != out[:, 2]) & (out[:, 2] != out[:, 0])]
    border = vertices[boundary_edges(out)[0]]
    if len(border):
        stray = _near_segments(border.mean(axis=1), rims)[2].min(axis=1) if len(rims) else np.full(len(border), np.inf)
        if (stray > np.linalg.norm(border[:, 1] - border[:, 0], axis=1)).any():
            return None
    used, out = np.unique(out, return_inverse=True)
    return vertices[used], out.reshape(-1, 3)


def _runs_along(v: np.ndarray, f: np.ndarray, segments: np.ndarray, rims: np.ndarray) -> list[list[int]]:
    """A slab's border along a cut (`segments` `(c,2,3)`): its border edges with both ends on the cut, walked as
    its faces wind them, as paths of vertex indices (each vertex on one)."""
    border, owner = boundary_edges(f)
    if not len(border):
        return []
    ids = np.unique(border)
    seg, _, d = _near_segments(v[ids], segments)
    best = d.argmin(axis=1)
    rows = np.arange(len(ids))
    # within half an edge: the cut's there or the slab's own border's, whichever is longer (open3d's collapses
    # along a cut that zigzags over the face's fine edges place a vertex off it by up to the zigzag's width)
    length = np.zeros(len(v))
    np.maximum.at(length, border.ravel(), np.repeat(np.linalg.norm(v[border[:, 1]] - v[border[:, 0]], axis=1), 2))
    reach = 0.5 * np.maximum(np.linalg.norm(segments[seg[rows, best], 1] - segments[seg[rows, best], 0], axis=1),
                             length[ids])
    d_rim = _near_segments(v[ids], rims)[2].min(axis=1) if len(rims) else np.full(len(ids), np.inf)
    on = set(ids[(d[rows, best] < reach) & (d[rows, best] <= d_rim + 1e-3 * reach)].tolist())
    # the border's edges as their faces wind them: reversed where the face has them the other way round
    wound = ((f[owner] == border[:, :1]) & (np.roll(f[owner], -1, axis=1) == border[:, 1:])).any(axis=1)
    border = np.where(wound[:, None], border, border[:, ::-1])
    step = {p: q for p, q in border.tolist() if p in on and q in on}
    starts = set(step) - set(step.values())
    seen, paths = set(), []
    for s in list(starts) + list(step):
        if s in seen or s not in step:
            continue
        path = [s]
        seen.add(s)
        while path[-1] in step and step[path[-1]] not in seen:
            path.append(step[path[-1]])
            seen.add(path[-1])
        if path[-1] in step:  # a loop: closed at its start
            path.append(step[path[-1]])
        paths.append(path)
    return paths


def _split(paths: list[list[int]], at: set) -> list[list[int]]:
    """Each path cut at the vertices in `at` (a cut vertex ends one piece and starts the next)."""
    out = []
    for path in paths:
        piece = [path[0]]
        for p in path[1:]:
            piece.append(p)
            if p in at:
                out.append(piece)
                piece = [p]
        if len(piece) > 1:
            out.append(piece)
    return out


def _merged(vertices: np.ndarray, faces: np.ndarray, matched: list, weld: np.ndarray) -> np.ndarray:
    """`faces` with each matched pair of runs made one row of vertices: by the fraction of its own arc length
    along its run, a vertex of one side is put into the other's edge that spans it (its face split into a fan
    from the opposite corner, wound as it was); a vertex of each at one fraction are welded (`weld`, in place)."""
    on_run = np.zeros(len(vertices), bool)
    on_run[[p for pair in matched for run in pair for p in run]] = True
    touched = np.flatnonzero(on_run[faces].sum(axis=1) >= 2)
    tris = [tuple(t) for t in faces[touched].tolist()]
    holder = {}  # an edge along a run, as its face winds it -> that face's place in `tris`

    def note(j):
        t = tris[j]
        for p, q in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if on_run[p] and on_run[q]:
                holder[p, q] = j

    for j in range(len(tris)):
        note(j)

    def split(p, q, inner):
        """The face wound p -> q made a fan through `inner`, in order from p to q."""
        j = holder.get((p, q))
        if j is None or not inner:
            return
        t = tris[j]
        while (t[0], t[1]) != (p, q):
            t = (t[1], t[2], t[0])
        row = [p, *inner, q]
        tris[j] = (row[0], row[1], t[2])
        note(j)
        for n in range(1, len(row) - 1):
            tris.append((row[n], row[n + 1], t[2]))
            note(len(tris) - 1)

    def fraction(run):
        steps = np.linalg.norm(np.diff(vertices[run], axis=0), axis=1)
        return np.r_[0.0, np.cumsum(steps)] / max(steps.sum(), 1e-300)

    for ra, rb in matched:  # in their own slabs' numbers (the welds apply after)
        fa, fb = fraction(ra), fraction(rb)
        same = {j: i for j in range(1, len(rb) - 1) for i in range(1, len(ra) - 1) if abs(fa[i] - fb[j]) < 1e-9}
        for j, i in same.items():
            weld[rb[j]] = ra[i]
        for k in range(len(ra) - 1):  # a's edges, wound a[k] -> a[k+1], take b's vertices between
            split(ra[k], ra[k + 1], [rb[j] for j in range(1, len(rb) - 1)
                                     if fa[k] < fb[j] < fa[k + 1] and j not in same])
        taken = set(same.values())
        for k in range(len(rb) - 1):  # b's, wound b[k+1] -> b[k], take a's between, from b[k+1] back
            split(rb[k + 1], rb[k], [ra[i] for i in range(len(ra) - 2, 0, -1)
                                    if fb[k] < fa[i] < fb[k + 1] and i not in taken])
    kept = np.ones(len(faces), bool)
    kept[touched] = False
    return np.concatenate([faces[kept], np.array(tris, dtype=np.int64).reshape(-1, 3)])


def _near_segments(points: np.ndarray, segments: np.ndarray, k: int = 8) -> tuple[np.ndarray, ...]:
    """For points `(p,3)`, the `k` segments of `(s,2,3)` whose midpoints are nearest, nearest first: their indices
    `(p,k)`, each point's parameter along them `(p,k)` in [0, 1], and its distances to them `(p,k)`."""
    k = min(k, len(segments))
    _, near = cKDTree(segments.mean(axis=1)).query(points, k=k)
    near = near.reshape(len(points), k)
    a, ab = segments[near, 0], segments[near, 1] - segments[near, 0]
    s = np.clip(((points[:, None] - a) * ab).sum(2) / np.maximum((ab * ab).sum(2), 1e-300), 0, 1)
    return near, s, np.linalg.norm(a + s[..., None] * ab - points[:, None], axis=2)

