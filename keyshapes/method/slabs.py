"""Open3D's quadric decimation of a big mesh in slabs, side by side on the cores there are, the slabs' seams
stitched back (issue 48).

Open3D's pass costs more than in proportion to its size: the 714k avatar's face, 697k triangles, takes 5.2 s whole
and 0.74 s a quarter (ad hoc), so slabs pay on one core and two cores halve that again. Each slab is decimated to
a little more than its share of the target (`SLACK`); a border costs open3d more to collapse, so each side of a
cut keeps most of the cut's vertices (80 % at 178.7k vertices, ad hoc) and moves the rest along it. Where one side
has a seam vertex the other has not, the other's seam edge is split there (a fan from the edge's face); then the
two sides' seam vertices at one place are welded, and the slabs meet edge to edge, with no crack. A last pass over the stitched mesh (a fifth of the
collapses) takes it to the target and thins the seams' denser rows."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .cores import spread
from .gradients import boundary_edges

SLACK = 1.25  # each slab keeps this many times its share of the target's faces, for the last pass to choose from
SEAM_WEIGHT = 1.0
SLAB_FACES = 175_000  # faces a slab may have: fewer slabs than cores only where the mesh is smaller


def quadric(vertices: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Open3D's quadric error edge collapses (Garland & Heckbert) down to `target` faces: vertices `(p,3)`, faces
    `(q,3)`; a mesh's openings stay open (the collapses keep its topology)."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    simple = mesh.simplify_quadric_decimation(max(4, int(target)))
    return np.asarray(simple.vertices), np.asarray(simple.triangles).astype(np.int64)


def slab_count(faces: int, cores: int) -> int:
    """Slabs for a mesh of `faces` faces on `cores` cores: a multiple of the cores, each of at most `SLAB_FACES`."""
    if cores <= 1 and faces <= SLAB_FACES:
        return 1
    per_core = math.ceil(faces / (max(1, cores) * SLAB_FACES))
    return max(1, cores) * per_core


def decimated_in_slabs(vertices: np.ndarray, faces: np.ndarray, target: int, cores: int, axis: int = 0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`quadric(vertices, faces, target)` by slabs across `axis` of equal face counts, each decimated in a process
    of its own (`cores.spread`), stitched (`stitch`) and passed over once more. Vertices `(p,3)`, faces `(q,3)`."""
    k = slab_count(len(faces), cores)
    if k == 1:
        return quadric(vertices, faces, target)
    centre = vertices[faces].mean(axis=1)[:, axis]
    slab = np.searchsorted(np.quantile(centre, np.linspace(0, 1, k + 1)[1:-1]), centre)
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
    v, f = stitch(pieces, seams(vertices, faces, slab), vertices[rims])
    return quadric(v, f, target)


def seams(vertices: np.ndarray, faces: np.ndarray, slab: np.ndarray) -> list[tuple[np.ndarray, tuple[int, int]]]:
    """The cuts between slabs (`slab` `(m,)`, each face's) as polylines: a list of (points `(c,3)`, the two slabs),
    each a chain of the edges whose two faces lie in different slabs, end to end (a closed one repeats its start)."""
    m = len(faces)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(m), 3)
    key = edges[:, 0].astype(np.int64) * (int(faces.max()) + 1) + edges[:, 1]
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
           ) -> tuple[np.ndarray, np.ndarray]:
    """Decimated slabs `[(vertices, faces)]` made one mesh along the `cuts` (`seams`). A slab's border vertex is on
    a cut between it and another slab where it is nearer that cut than any of the mesh's own rims (`rims`, its
    border edges' ends `(r,2,3)`) and within half the cut's median edge (open3d moves a few along it); it is
    placed on the cut by its arc length. A seam edge of one side with the other side's seam vertices between its
    ends is split there into a fan; vertices at one place on both sides are welded."""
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

    on_cut: dict[int, tuple[int, float]] = {}  # a border vertex on a cut of its slab's: (chain, arc length)
    seam_edges = []  # (slab, u, w) in the stitched mesh's vertex numbers
    for i, (v, f) in enumerate(pieces):
        mine = np.flatnonzero([i in sides for _, sides in cuts])
        border, _ = boundary_edges(f)
        ids = np.unique(border)
        if not len(mine) or not len(ids):
            continue
        own = np.isin(chain_of, mine)
        seg, s, d = _nearest_segment(v[ids], segments[own])
        seg = np.flatnonzero(own)[seg]
        d_rim = _nearest_segment(v[ids], rims)[2] if len(rims) else np.full(len(ids), np.inf)
        hit = (d < reach) & (d <= d_rim + tol)  # a cut ends on a rim: its end is on both
        for vid, sg, t in zip(ids[hit], seg[hit], (arc[seg] + s * seg_len[seg])[hit]):
            on_cut[int(vid) + int(offsets[i])] = (int(chain_of[sg]), float(t))
        for u, w in (border + offsets[i]).tolist():
            if u in on_cut and w in on_cut and on_cut[u][0] == on_cut[w][0]:
                seam_edges.append((i, u, w))

    slab_of = np.searchsorted(offsets, np.arange(len(vertices)), side="right") - 1
    along: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # chain -> its vertices' arc lengths, ids, in order
    for vid, (c, t) in on_cut.items():
        along.setdefault(c, []).append((t, vid))
    weld = np.arange(len(vertices))  # a higher slab's vertex onto the lower slab's at the same place
    for c, items in along.items():
        items.sort()
        ts, ids = np.array([t for t, _ in items]), np.array([vid for _, vid in items])
        for j in np.flatnonzero((np.diff(ts) < tol) & (slab_of[ids[1:]] != slab_of[ids[:-1]])):
            lo, hi = sorted((ids[j], ids[j + 1]), key=lambda x: slab_of[x])
            weld[hi] = weld[lo]
        along[c] = ts, ids

    # the faces with a seam edge, as a list to split in place: a seam edge -> the faces that have had it
    flat = np.concatenate([f + o for (_, f), o in zip(pieces, offsets)])
    seamy = np.zeros(len(vertices), bool)
    seamy[list(on_cut)] = True
    touched = np.flatnonzero(seamy[flat].sum(axis=1) >= 2)
    tris = [tuple(t) for t in flat[touched].tolist()]
    edge_face: dict[tuple[int, int], list[int]] = {}
    for j, tri in enumerate(tris):
        _note(edge_face, seamy, tri, j)
    for i, u, w in seam_edges:
        c = on_cut[u][0]
        ts, ids = along[c]
        tu, tw = on_cut[u][1], on_cut[w][1]
        if closed[c] and abs(tw - tu) > lengths[c] / 2:  # the edge crosses a loop's start: unroll the loop there
            ts = np.where(ts < lengths[c] / 2, ts + lengths[c], ts)
            tu, tw = (t + lengths[c] if t < lengths[c] / 2 else t for t in (tu, tw))
        lo, hi = min(tu, tw), max(tu, tw)
        between = (ts > lo + tol) & (ts < hi - tol) & (slab_of[ids] != i)
        holder = [j for j in edge_face.get((min(u, w), max(u, w)), ()) if {u, w} <= set(tris[j])]
        if not between.any() or not holder:
            continue
        extra = ids[between][np.argsort(ts[between] if tu < tw else -ts[between])].tolist()  # from u towards w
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
    used, out = np.unique(out, return_inverse=True)
    return vertices[used], out.reshape(-1, 3)


def _note(edge_face: dict, seamy: np.ndarray, tri: tuple, j: int) -> None:
    """Remember that face `j` has the seam edges of `tri` (those with both ends on a cut)."""
    for p, q in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
        if seamy[p] and seamy[q]:
            edge_face.setdefault((min(p, q), max(p, q)), []).append(j)


def _nearest_segment(points: np.ndarray, segments: np.ndarray, k: int = 8) -> tuple[np.ndarray, ...]:
    """For points `(p,3)`, the nearest of the segments `(s,2,3)` among the `k` whose midpoints are nearest: its
    index `(p,)`, the parameter along it `(p,)` in [0, 1], and the distance `(p,)`."""
    k = min(k, len(segments))
    _, near = cKDTree(segments.mean(axis=1)).query(points, k=k)
    near = near.reshape(len(points), k)
    a, ab = segments[near, 0], segments[near, 1] - segments[near, 0]
    s = np.clip(((points[:, None] - a) * ab).sum(2) / np.maximum((ab * ab).sum(2), 1e-300), 0, 1)
    d = np.linalg.norm(a + s[..., None] * ab - points[:, None], axis=2)
    best = d.argmin(axis=1)
    rows = np.arange(len(points))
    return near[rows, best], s[rows, best], d[rows, best]
