"""Open3D's quadric decimation of a big mesh in slabs, side by side on the cores there are, the slabs' seams
stitched back (issue 48).

Open3D's pass costs more than in proportion to its size: the 714k avatar's face, 697k triangles, takes 5.2 s whole
and 0.74 s a quarter (ad hoc), so slabs pay on one core and two cores halve that again. Each slab is decimated to
a little more than its share of the target (`SLACK`); a border costs open3d more to collapse, so each side of a
cut keeps most of the cut's vertices (80 % at 178.7k vertices, ad hoc) and moves the rest along it. Where one side
has a seam vertex the other has not, the other's seam edge is split there (a fan from the edge's face); then the
two sides' seam vertices at one place are welded, and the slabs meet edge to edge, with no crack. A last pass
over the stitched mesh (a fifth of the collapses) takes it to the target and thins the seams' denser rows.

Slabs are few (`SLAB_FACES`) and never so thin that three meet at a vertex (`slabs_of`): six across the 714k
avatar's face, where the far skin's faces are 2 cm wide, left seams open. A seam left open all the same (a border
edge far from every rim) makes the whole pass run instead: slower, never wrong."""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .cores import spread
from .gradients import boundary_edges

SLACK = 1.25  # each slab keeps this many times its share of the target's faces, for the last pass to choose from
SEAM_WEIGHT = 1.0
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
        low, high = np.full(len(vertices), k), np.full(len(vertices), -1)
        np.minimum.at(low, faces.ravel(), np.repeat(slab, 3))
        np.maximum.at(high, faces.ravel(), np.repeat(slab, 3))
        if (high - low).max() <= 1:
            return slab
    return np.zeros(len(faces), dtype=np.int64)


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


def seams(vertices: np.ndarray, faces: np.ndarray, slab: np.ndarray) -> list[tuple[np.ndarray, tuple[int, int]]]:
    """The cuts between slabs (`slab` `(m,)`, each face's) as polylines: a list of (points `(c,3)`, the two slabs),
    each a chain of the edges whose two faces lie in different slabs, end to end (a closed one repeats its start)."""
    # only faces with a corner in two slabs can have a cut edge: the edge sort runs over a few percent of them
    corner_slab = np.repeat(slab, 3)
    low, high = np.full(len(vertices), slab.max() + 1), np.full(len(vertices), -1)
    np.minimum.at(low, faces.ravel(), corner_slab)
    np.maximum.at(high, faces.ravel(), corner_slab)
    border = np.flatnonzero((low != high)[faces].any(axis=1))
    edges = np.sort(np.concatenate([faces[border][:, [0, 1]], faces[border][:, [1, 2]], faces[border][:, [2, 0]]]),
                    axis=1)
    owner = np.tile(border, 3)
    key = edges[:, 0].astype(np.int64) * len(vertices) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, edges, owner = key[order], edges[order], owner[order]
    pair = np.flatnonzero((key[1:] == key[:-1]) & (slab[owner[1:]] != slab[owner[:-1]]))
    cut = edges[pair]
    sides = np.sort(np.stack([slab[owner[pair]], slab[owner[pair + 1]]], axis=1), axis=1)
    out = []
    for a, b in np.unique(sides, axis=0):
        mine = cut[(sides[:, 0] == a) & (sides[:, 1] == b)]
        for chain in _chains(mine):
            out.append((vertices[chain], (int(a), int(b))))
    return out


def _chains(edges: np.ndarray) -> list[np.ndarray]:
    """The edges `(e,2)` of a graph cut into paths that end where a vertex has other than two edges, and loops."""
    neighbours: dict[int, list[int]] = {}
    for u, v in edges.tolist():
        neighbours.setdefault(u, []).append(v)
        neighbours.setdefault(v, []).append(u)
    seen: set[tuple[int, int]] = set()
    chains = []

    def walk(start, nxt):
        path = [start]
        prev, here = start, nxt
        while True:
            seen.add((min(prev, here), max(prev, here)))
            path.append(here)
            if len(neighbours[here]) != 2 or here == start:
                return np.array(path)
            step = [w for w in neighbours[here] if (min(here, w), max(here, w)) not in seen]
            if not step:
                return np.array(path)
            prev, here = here, step[0]

    ends = [u for u, n in neighbours.items() if len(n) != 2]
    for u in ends + list(neighbours):
        for v in neighbours[u]:
            if (min(u, v), max(u, v)) not in seen:
                chains.append(walk(u, v))
    return chains


def stitch(pieces: list[tuple[np.ndarray, np.ndarray]], cuts: list, rims: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray] | None:
    """Decimated slabs `[(vertices, faces)]` made one mesh along the `cuts` (`seams`). A slab's border vertex is on
    a cut between it and another slab where it is nearer that cut than any of the mesh's own rims (`rims`, its
    border edges' ends `(r,2,3)`) and within half the cut's median edge (open3d moves a few along it); it is
    placed on the cut by its arc length. A seam edge of one side with the other side's seam vertices between its
    ends is split there into a fan; vertices at one place on both sides are welded. None where a seam is left
    open (a border edge with both ends on one cut)."""
    offsets = np.cumsum([0] + [len(v) for v, _ in pieces])
    vertices = np.concatenate([v for v, _ in pieces])
    segments, chain_of, arc, lengths, closed = [], [], [], [], []
    for c, (points, _) in enumerate(cuts):
        step = np.linalg.norm(np.diff(points, axis=0), axis=1)
        segments.append(np.stack([points[:-1], points[1:]], axis=1))
        chain_of.append(np.full(len(step), c))
        arc.append(np.r_[0.0, np.cumsum(step)[:-1]])
        lengths.append(step.sum())
        closed.append(bool(np.array_equal(points[0], points[-1])))
    segments, chain_of, arc = np.concatenate(segments), np.concatenate(chain_of), np.concatenate(arc)
    seg_len = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    reach, tol = 0.5 * np.median(seg_len), 1e-3 * np.median(seg_len)
    rims = np.zeros((0, 2, 3)) if rims is None else rims

    on_cut: dict[int, dict[int, float]] = {}  # a border vertex on cuts of its slab's: chain -> arc length
    seam_edges = []  # (slab, u, w, chain) in the stitched mesh's vertex numbers
    for i, (v, f) in enumerate(pieces):
        mine = np.flatnonzero([i in sides for _, sides in cuts])
        border, _ = boundary_edges(f)
        ids = np.unique(border)
        if not len(mine) or not len(ids):
            continue
        own = np.flatnonzero(np.isin(chain_of, mine))
        seg, s, d = _near_segments(v[ids], segments[own])
        seg = own[seg]
        best = d.min(axis=1)
        d_rim = _near_segments(v[ids], rims)[2].min(axis=1) if len(rims) else np.full(len(ids), np.inf)
        hit = (best < reach) & (best <= d_rim + tol)  # a cut ends on a rim: its end is on both
        # on every cut as near as the nearest: where three slabs meet, or a thin slab pinches to a vertex between
        # its neighbours, the vertex is on two cuts
        for vid, sg, t, near in zip(ids[hit] + offsets[i], seg[hit], (arc[seg] + s * seg_len[seg])[hit],
                                    d[hit] <= best[hit, None] + tol):
            on_cut[int(vid)] = {}
            for c, at in zip(chain_of[sg[near]].tolist(), t[near].tolist()):
                on_cut[int(vid)].setdefault(c, at)
        for u, w in (border + offsets[i]).tolist():
            if u in on_cut and w in on_cut:
                seam_edges += [(i, u, w, c) for c in on_cut[u].keys() & on_cut[w].keys()]

    slab_of = np.searchsorted(offsets, np.arange(len(vertices)), side="right") - 1
    along: dict = {}  # chain -> its seam vertices' arc lengths, ids and slabs, in order along it
    for vid, chains in on_cut.items():
        for c, t in chains.items():
            along.setdefault(c, []).append((t, vid))
    same = []  # pairs of vertices of two slabs at one place on a cut, welded below
    for c, items in along.items():
        items.sort()
        ts, ids = np.array([t for t, _ in items]), np.array([vid for _, vid in items])
        j = np.flatnonzero((np.diff(ts) < tol) & (slab_of[ids[1:]] != slab_of[ids[:-1]]))
        same.append(np.stack([ids[j], ids[j + 1]], axis=1))
        along[c] = ts.tolist(), ids.tolist(), slab_of[ids].tolist()
    # each place's copies onto its lowest-numbered one (the lowest slab's)
    pairs = np.concatenate(same) if same else np.zeros((0, 2), int)
    label = connected_components(sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                               shape=(len(vertices),) * 2), directed=False)[1]
    first = np.full(label.max() + 1, len(vertices))
    np.minimum.at(first, label, np.arange(len(vertices)))
    weld = first[label]

    def others_between(c: int, tu: float, tw: float, i: int) -> list[int]:
        """Seam vertices of slabs other than `i` strictly between arc lengths `tu` and `tw` on cut `c`, in order
        from `tu` towards `tw` (the short way round a closed cut)."""
        ts, ids, owner = along[c]
        lo, hi = min(tu, tw), max(tu, tw)
        if closed[c] and hi - lo > lengths[c] / 2:  # from `hi` on through the loop's start to `lo`
            js, forward = [*range(bisect_right(ts, hi + tol), len(ts)), *range(bisect_left(ts, lo - tol))], tu > tw
        else:
            js, forward = range(bisect_right(ts, lo + tol), bisect_left(ts, hi - tol)), tu < tw
        picked = [ids[j] for j in js if owner[j] != i]
        return picked if forward else picked[::-1]

    # the faces with a seam edge, as a list to split in place: a seam edge -> the faces that have had it
    flat = np.concatenate([f + o for (_, f), o in zip(pieces, offsets)])
    seamy = np.zeros(len(vertices), bool)
    seamy[list(on_cut)] = True
    touched = np.flatnonzero(seamy[flat].sum(axis=1) >= 2)
    tris = [tuple(t) for t in flat[touched].tolist()]
    edge_face: dict[tuple[int, int], list[int]] = {}
    for j, tri in enumerate(tris):
        _note(edge_face, seamy, tri, j)
    for i, u, w, c in seam_edges:
        extra = others_between(c, on_cut[u][c], on_cut[w][c], i)
        holder = [j for j in edge_face.get((min(u, w), max(u, w)), ()) if {u, w} <= set(tris[j])] if extra else ()
        if not holder:
            continue
        tri = tris[holder[0]]
        while {tri[0], tri[1]} != {u, w}:  # turned so that its edge u-w comes first, either way round
            tri = (tri[1], tri[2], tri[0])
        p, q, r = tri
        row = [p] + (extra if p == u else extra[::-1]) + [q]
        fan = [(row[n], row[n + 1], r) for n in range(len(row) - 1)]
        tris[holder[0]] = fan[0]
        _note(edge_face, seamy, fan[0], holder[0])
        for tri in fan[1:]:
            tris.append(tri)
            _note(edge_face, seamy, tri, len(tris) - 1)
    kept = np.ones(len(flat), bool)
    kept[touched] = False
    out = weld[np.concatenate([flat[kept], np.array(tris, dtype=np.int64).reshape(-1, 3)])]
    out = out[(out[:, 0] != out[:, 1]) & (out[:, 1] != out[:, 2]) & (out[:, 2] != out[:, 0])]
    # a seam left open shows as a border edge farther from every rim the mesh had than its own length (a rim
    # decimated to chords strays less than that; a cut's end on a rim may be one side's edge alone, on the rim)
    border = vertices[boundary_edges(out)[0]]
    if len(border):
        stray = _near_segments(border.mean(axis=1), rims)[2].min(axis=1) if len(rims) else np.full(len(border), np.inf)
        if (stray > np.maximum(reach, np.linalg.norm(border[:, 1] - border[:, 0], axis=1))).any():
            return None
    used, out = np.unique(out, return_inverse=True)
    return vertices[used], out.reshape(-1, 3)


def _note(edge_face: dict, seamy: np.ndarray, tri: tuple, j: int) -> None:
    """Remember that face `j` has the seam edges of `tri` (those with both ends on a cut)."""
    for p, q in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
        if seamy[p] and seamy[q]:
            edge_face.setdefault((min(p, q), max(p, q)), []).append(j)


def _near_segments(points: np.ndarray, segments: np.ndarray, k: int = 8) -> tuple[np.ndarray, ...]:
    """For points `(p,3)`, the `k` segments of `(s,2,3)` whose midpoints are nearest, nearest first: their indices
    `(p,k)`, each point's parameter along them `(p,k)` in [0, 1], and its distances to them `(p,k)`."""
    k = min(k, len(segments))
    _, near = cKDTree(segments.mean(axis=1)).query(points, k=k)
    near = near.reshape(len(points), k)
    a, ab = segments[near, 0], segments[near, 1] - segments[near, 0]
    s = np.clip(((points[:, None] - a) * ab).sum(2) / np.maximum((ab * ab).sum(2), 1e-300), 0, 1)
    return near, s, np.linalg.norm(a + s[..., None] * ab - points[:, None], axis=2)

