"""The key-shape generator against ground truth: self-transfer, known transforms, remeshing, shape warps."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbd_retarget.keyshapes import BlendshapeModel, InputError, Landmarks
from rgbd_retarget.keyshapes.method.closest import Surface, closest_on_triangles
from rgbd_retarget.keyshapes.method.correspondence import correspondences
from rgbd_retarget.keyshapes.method.pipeline import Options, generate
from rgbd_retarget.keyshapes.method.quality import blink_ratio, jaw_ratio
from rgbd_retarget.keyshapes.method.registration import register
from rgbd_retarget.keyshapes.truth.variants import WARPS, remeshed, warped


def relative_errors(rig, truth, names, min_motion=5e-4):
    """Per shape ‖error‖ / ‖truth‖ over the shapes that move the avatar by at least `min_motion` (metres)."""
    out = {}
    for i, name in enumerate(names):
        if np.abs(truth[i]).max() >= min_motion:
            out[name] = np.linalg.norm(rig.deltas[i] - truth[i]) / np.linalg.norm(truth[i])
    return out


def test_unoccluded_sees_out_only_where_nothing_is_in_the_way():
    # a floor at z = 0 and a roof at z = 1 over x < 0
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    roof = floor * [0.5, 1, 0] + [-1, 0, 1]
    surface = Surface(np.r_[floor, roof], np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]))
    points = np.array([[-1, 0, 0], [0.5, 0, 0], [1.5, 0, 0]], float)
    up = np.array([[0, 0, 1.0]])
    slant = np.array([[-np.sqrt(0.5), 0, np.sqrt(0.5)]])  # toward the roof
    assert surface.unoccluded(points, up).tolist() == [False, True, True]
    assert surface.unoccluded(points, slant).tolist() == [False, False, True]
    assert surface.unoccluded(points, np.r_[up, slant]).tolist() == [False, False, True]


def test_mean_curvature_is_one_over_the_radius_and_its_sign_the_winding():
    import trimesh

    from rgbd_retarget.keyshapes.method.gradients import mean_curvature

    sphere = trimesh.creation.icosphere(4, radius=2.0)
    h = mean_curvature(sphere.vertices, sphere.faces)
    assert np.allclose(h, 0.5, atol=0.08) and abs(np.median(h) - 0.5) < 0.02, (h.min(), h.max())
    assert np.allclose(mean_curvature(sphere.vertices, sphere.faces[:, ::-1]), -h)
    flat = trimesh.creation.box().subdivide().subdivide()  # a cube's faces: flat away from its edges
    inside = np.all(np.abs(flat.vertices) < 0.45, axis=1) | (np.sum(np.abs(flat.vertices) > 0.49, axis=1) == 1)
    assert np.allclose(mean_curvature(flat.vertices, flat.faces)[inside], 0, atol=1e-9)


def test_self_transfer_reproduces_the_source_within_1_percent(skin, source):
    rig, report = generate(BlendshapeModel(skin.neutral, skin.faces, landmarks=skin.landmarks), source)
    errors = relative_errors(rig, skin.deltas, skin.names)
    assert len(errors) >= 50
    worst = max(errors, key=errors.get)
    assert errors[worst] <= 0.01, (worst, errors[worst])
    np.testing.assert_array_equal(rig.neutral, skin.neutral)  # the avatar's own vertices, in input order
    assert max(s["far_drift"] for s in report["shapes"].values()) < 1e-4  # no free translation


def test_self_transfer_after_a_similarity_transform(skin, source):
    rot = Rotation.from_euler("xyz", [25, -70, 40], degrees=True).as_matrix()
    scale, move = 7.0, np.array([3.0, -1.0, 12.0])
    avatar = BlendshapeModel(scale * skin.neutral @ rot.T + move, skin.faces, landmarks=skin.landmarks)
    rig, _ = generate(avatar, source)
    truth = scale * skin.deltas @ rot.T
    errors = relative_errors(rig, truth, skin.names, min_motion=5e-4 * scale)
    assert max(errors.values()) <= 0.01, max(errors.items(), key=lambda kv: kv[1])


@pytest.fixture(scope="module")
def coarse(skin):
    return remeshed(skin, 1 / 3)


def test_remeshed_avatar_reproduces_the_interpolated_shapes(coarse, source):
    avatar, truth = coarse
    assert len(avatar.faces) < len(source.faces) / 2.5
    rig, _ = generate(avatar, source)
    errors = np.array(list(relative_errors(rig, truth, source.model.names).values()))
    # A face three times larger spans several source faces whose gradients differ (the crease of a smile, the
    # eyelid fold): one linear map cannot match them all, so the transfer is only as good as that average.
    # Measured: median 0.11, worst 0.30. Bounds leave some room for the platform, not for a regression.
    assert np.median(errors) <= 0.15
    assert errors.max() <= 0.35


def test_correspondences_lie_on_the_surface_not_on_vertices(coarse, source):
    avatar, _ = coarse
    lmat = avatar.landmarks.matrix(avatar.faces, avatar.n_vertices)
    registered = register(avatar.neutral, avatar.faces, lmat, source.landmarks, source.surface, source.length)
    mesh = Surface(registered, avatar.faces)
    pairs = correspondences(mesh, source.surface, 5 * source.length)
    tri = source.surface.vertices[source.surface.faces[pairs[:, 0]]]
    # distance from each avatar face's centroid to the source face it is paired with, and back
    a2s = np.linalg.norm(closest_on_triangles(mesh.centroids[pairs[:, 1]], *tri.transpose(1, 0, 2))
                         - mesh.centroids[pairs[:, 1]], axis=1)
    atri = registered[avatar.faces[pairs[:, 1]]]
    s2a = np.linalg.norm(closest_on_triangles(source.surface.centroids[pairs[:, 0]], *atri.transpose(1, 0, 2))
                         - source.surface.centroids[pairs[:, 0]], axis=1)
    gap = np.minimum(a2s, s2a)
    assert (gap > 0.01).mean() == 0.0
    assert np.quantile(gap, 0.99) < 0.002
    assert np.isin(np.arange(len(avatar.faces)), pairs[:, 1]).all()


@pytest.fixture(scope="module")
def warp_results(skin, source):
    base = BlendshapeModel(skin.neutral, skin.faces, landmarks=skin.landmarks)
    out = {}
    for warp in WARPS:
        avatar = warped(base, warp)
        for method in ("paper", "sumner"):
            rig, _ = generate(avatar, source, Options(method=method))
            out[warp, method] = {
                "blink": [blink_ratio(rig, "eyeBlink_L", "L"), blink_ratio(rig, "eyeBlink_R", "R")],
                "jaw": jaw_ratio(rig) / jaw_ratio(source.model),
            }
    return out


@pytest.mark.parametrize("warp", list(WARPS))
def test_paper_method_closes_eyes_and_opens_jaw_in_proportion(warp_results, warp):
    r = warp_results[warp, "paper"]
    assert all(-0.2 <= b <= 0.2 for b in r["blink"]), r
    assert abs(r["jaw"] - 1) <= 0.1, r


def test_paper_method_beats_sumner_on_shape_changed_avatars(warp_results, source):
    src_blink = blink_ratio(source.model, "eyeBlink_L", "L")

    def error(r):
        return sum(abs(b - src_blink) for b in r["blink"]) / 2 + abs(r["jaw"] - 1)

    paper = sum(error(warp_results[w, "paper"]) for w in WARPS)
    sumner = sum(error(warp_results[w, "sumner"]) for w in WARPS)
    assert paper < 0.6 * sumner, (paper, sumner)
    sumner_fails = [w for w in WARPS if not (all(-0.2 <= b <= 0.2 for b in warp_results[w, "sumner"]["blink"])
                                             and abs(warp_results[w, "sumner"]["jaw"] - 1) <= 0.1)]
    assert sumner_fails  # the baseline really is worse somewhere, or the comparison shows nothing


@pytest.mark.parametrize("scale", [1000.0, 0.001])
def test_avatar_at_any_scale(skin, source, scale):
    avatar = BlendshapeModel(skin.neutral * scale, skin.faces, landmarks=skin.landmarks)
    rig, _ = generate(avatar, source)
    i = skin.index("jawOpen")
    np.testing.assert_allclose(rig.deltas[i] / scale, skin.deltas[i], atol=2e-4)


def test_extra_parts_without_landmarks_stay_still(skin, source):
    hat = np.array([[0, 0.2, 0], [0.05, 0.2, 0], [0, 0.25, 0], [0, 0.2, 0.05]]) + skin.neutral.mean(axis=0)
    hat_faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]) + skin.n_vertices
    avatar = BlendshapeModel(np.r_[skin.neutral, hat], np.r_[skin.faces, hat_faces], landmarks=skin.landmarks)
    rig, _ = generate(avatar, source)
    assert np.abs(rig.deltas[:, skin.n_vertices:]).max() == 0
    i = skin.index("jawOpen")
    np.testing.assert_allclose(rig.deltas[i, : skin.n_vertices], skin.deltas[i], atol=2e-4)


def test_open_and_non_manifold_avatar_still_works(skin, source):
    # cut a hole in the forehead and glue a fin onto one edge (an edge with three faces)
    centre = skin.landmark_positions()[:10].mean(axis=0) + [0, 0.03, 0]
    keep = np.linalg.norm(skin.neutral[skin.faces].mean(axis=1) - centre, axis=1) > 0.01
    a, b = skin.faces[np.flatnonzero(keep)[0], :2]
    fin = skin.n_vertices
    faces = np.r_[skin.faces[keep], [[a, b, fin]]]
    vertices = np.r_[skin.neutral, [skin.neutral[a] + [0, 0, 0.01]]]
    face_of = {f: i for i, f in enumerate(np.flatnonzero(keep))}
    marks = Landmarks(np.array([face_of[f] for f in skin.landmarks.face]), skin.landmarks.bary, skin.landmarks.vertex)
    rig, _ = generate(BlendshapeModel(vertices, faces, landmarks=marks), source)
    assert np.isfinite(rig.deltas).all()
    i = skin.index("eyeBlink_L")
    assert blink_ratio(rig, "eyeBlink_L", "L") < 0.2
    assert np.abs(rig.deltas[i]).max() < 2 * np.abs(skin.deltas[i]).max()


def test_bad_landmarks_are_refused_in_one_line(skin, source):
    # collinear: 51 vertices along one straight row of a synthetic strip glued to the mesh
    line = np.c_[np.linspace(0, 1, 51), np.zeros(51), np.zeros(51)]
    strip_v = np.r_[line, line + [0, 0.01, 0]]
    strip_f = np.array([[i, i + 1, i + 51] for i in range(50)] + [[i + 1, i + 52, i + 51] for i in range(50)])
    collinear = BlendshapeModel(strip_v, strip_f, landmarks=Landmarks.from_vertices(np.arange(51), strip_f))
    with pytest.raises(InputError, match="collinear"):
        generate(collinear, source)
    # on two separate parts
    hat_v = np.r_[skin.neutral, [[0, 1, 0], [0.1, 1, 0], [0, 1.1, 0]]]
    hat_f = np.r_[skin.faces, [[skin.n_vertices, skin.n_vertices + 1, skin.n_vertices + 2]]]
    idx = skin.landmarks.vertex.copy()
    idx[0] = skin.n_vertices
    two = BlendshapeModel(hat_v, hat_f, landmarks=Landmarks.from_vertices(idx, hat_f))
    with pytest.raises(InputError, match="not on the face"):
        generate(two, source)
    no_marks = BlendshapeModel(skin.neutral, skin.faces)
    with pytest.raises(InputError, match="--landmarks"):
        generate(no_marks, source)
    with pytest.raises(InputError, match="unknown method"):
        Options(method="magic")


def test_the_lids_close_by_the_sources_fraction_of_their_own_gap(source):
    """The carried lid motion shuts each lid pair's gap, along the avatar's own gap, by the fraction the
    source's shuts along its own, for an eye turned to face sideways and squashed; on the source itself the
    correction changes nothing."""
    from rgbd_retarget.keyshapes.method.landmark_motion import LID_PAIRS, carried_motion, part_maps
    from rgbd_retarget.keyshapes.landmarks import PARTS, dlib

    s, motion = source.landmarks, source.landmark_motion
    identity = {part: np.eye(3) for part in PARTS}
    same = carried_motion(part_maps(s, s, identity), motion, s, s)
    np.testing.assert_allclose(same, motion, atol=1e-12)
    avatar = s.copy()
    for part in ("eye_left", "eye_right"):
        idx = PARTS[part]
        centre = s[idx].mean(axis=0)
        turn = Rotation.from_euler("y", 80 if part == "eye_left" else -80, degrees=True).as_matrix()
        avatar[idx] = centre + ((s[idx] - centre) * [1.3, 0.6, 1.0]) @ turn.T
    carried = carried_motion(part_maps(s, avatar, identity), motion, s, avatar)
    for upper, lower in LID_PAIRS:
        u, lo = dlib(upper), dlib(lower)
        g_s, g_a = s[u] - s[lo], avatar[u] - avatar[lo]
        want = (motion[:, u] - motion[:, lo]) @ g_s / (g_s @ g_s)
        np.testing.assert_allclose((carried[:, u] - carried[:, lo]) @ g_a / (g_a @ g_a), want, atol=1e-9)
    blink = source.model.index("eyeBlink_L")
    assert abs(want[blink]) > 0.5  # a blink shuts most of the gap, so the test is not of nothing


def test_batched_back_substitution_equals_per_shape_solves(skin, source):
    import scipy.sparse.linalg as spla

    from rgbd_retarget.keyshapes.method.gradients import gradient_operator
    from rgbd_retarget.keyshapes.method.transfer import PairedTargets, Transfer, TransferWeights

    pairs = np.stack([np.arange(len(skin.faces))] * 2, axis=1)
    lmat = skin.landmarks.matrix(skin.faces, skin.n_vertices)
    g, projectors = gradient_operator(skin.neutral, skin.faces)
    targets = PairedTargets(pairs, len(skin.faces), source.gradients, projectors, TransferWeights())
    tr = Transfer(g, skin.faces, lmat, targets, source.length)
    batched = tr.solve(source.landmark_motion, batch=8)
    k = tr.matrix
    for j in (skin.index("jawOpen"), skin.index("eyeBlink_R")):
        rhs = tr.rhs(slice(j, j + 1), source.landmark_motion)
        single = spla.spsolve(k.tocsc(), rhs)
        np.testing.assert_allclose(batched[j], single, atol=1e-10)


def test_work_shared_over_two_processes_gives_the_answer_of_one(skin, source):
    """The local maps made in a forked child beside the sampling, and the transfer's batches, the carry from a
    proxy and the report's shapes in two processes: the same key shapes to the bit as in one process, the same
    report, with the progress reaching every shape."""
    seen = []
    proxy = skin.n_vertices - 1  # solved on a proxy of half the vertices, then carried to every vertex
    one, one_report = generate(skin, source, Options(cores=1, proxy=proxy))
    two, two_report = generate(skin, source, Options(cores=2, proxy=proxy),
                               progress=lambda stage, i, n: seen.append((stage, i, n)))
    assert two_report["avatar"]["proxy_vertices"] < skin.n_vertices
    np.testing.assert_array_equal(two.deltas, one.deltas)
    assert two_report["shapes"] == one_report["shapes"]
    for stage in ("transfer", "carry"):
        steps = [(i, n) for s, i, n in seen if s == stage]
        assert steps[-1] == (skin.n_shapes, skin.n_shapes) and steps[0][0] < skin.n_shapes, stage


def test_a_refactorised_system_answers_as_a_fresh_solve(skin, source):
    """The registration's matrices share one ordering: refactorising a matrix of the same pattern keeps the
    analysis, one of another pattern gets its own, and both solve as SciPy does."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from rgbd_retarget.keyshapes.method.gradients import gradient_operator
    from rgbd_retarget.keyshapes.method.solver import Refactorised

    g, _ = gradient_operator(skin.neutral, skin.faces)
    n = skin.n_vertices
    rng = np.random.default_rng(3)
    base = (g.T @ g).tocsc()
    base = base + sp.identity(n) * base.diagonal().mean()
    rhs = rng.normal(size=(n, 3))
    factor = Refactorised(base)
    other = base + (sp.eye(n, k=n // 2) + sp.eye(n, k=-(n // 2))) * 1e-2 * base.diagonal().mean()
    for k, same in ((base + sp.diags(rng.random(n)), True), (base + sp.diags(rng.random(n)), True), (other, False)):
        refactored = factor.refactor(k)
        assert (refactored is factor) == same
        factor = refactored
        expected = spla.spsolve(sp.csc_matrix(k), rhs)
        np.testing.assert_allclose(factor.solve(rhs), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    np.testing.assert_allclose(factor.solve(rhs[:, 0]), expected[:, 0], rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_a_run_of_matrices_keeps_its_ordering_on_small_systems_only(skin, monkeypatch):
    """Above `REFACTOR_UP_TO` unknowns the registration's rounds are factorised afresh by CHOLMOD (QDLDL's
    simplicial AMD factor was 3x slower at 178.7k), and answer the same."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from rgbd_retarget.keyshapes.method import solver
    from rgbd_retarget.keyshapes.method.gradients import gradient_operator

    g, _ = gradient_operator(skin.neutral, skin.faces)
    n = skin.n_vertices
    base = (g.T @ g).tocsc() + sp.identity(n)
    assert n <= solver.REFACTOR_UP_TO and isinstance(solver.for_a_run(base), solver.Refactorised)
    monkeypatch.setattr(solver, "REFACTOR_UP_TO", n - 1)
    factor = solver.for_a_run(base)
    assert isinstance(factor, solver.Factorised)
    k = base + sp.diags(np.random.default_rng(4).random(n))
    rhs = np.random.default_rng(5).normal(size=(n, 3))
    np.testing.assert_allclose(factor.refactor(k).solve(rhs), spla.spsolve(k.tocsc(), rhs), rtol=1e-8, atol=1e-10)


@pytest.fixture(scope="module")
def truth_results(ict, source):
    """ICT identity 2 (not the source's neutral), remeshed to 1/3, under three warps, both methods."""
    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.truth.groundtruth import case, identity_skin, relative_errors

    skin = identity_skin(ict, ict_dir(), 2)
    out = {}
    for warp in (None, "cartoon", "muzzle_side_eyes"):
        c = case(skin, warp, 1 / 3)
        truth = c.truth_model()
        for method in ("paper", "sumner"):
            rig, _ = generate(c.avatar, source, Options(method=method))
            out[warp, method] = {
                "mean": relative_errors(rig.deltas, c.truth)[c.movers].mean(),
                "blink": max(blink_ratio(rig, "eyeBlink_L", "L"), blink_ratio(rig, "eyeBlink_R", "R")),
                "jaw": jaw_ratio(rig) / jaw_ratio(truth),
            }
    return out


@pytest.mark.parametrize("warp,bound", [(None, 0.08), ("cartoon", 0.26), ("muzzle_side_eyes", 0.45)])
def test_paper_method_beats_sumner_against_ground_truth(truth_results, warp, bound):
    # Measured (identity 2, 1/3): none 0.058 vs 0.089, cartoon 0.204 vs 0.330, muzzle + side eyes 0.312 vs 0.776.
    paper, sumner = truth_results[warp, "paper"], truth_results[warp, "sumner"]
    assert paper["mean"] <= 0.9 * sumner["mean"], (paper, sumner)
    assert paper["mean"] <= bound, paper
    assert paper["blink"] <= 0.2 and 0.75 <= paper["jaw"] <= 1.33, paper


def test_a_big_avatar_is_solved_on_a_proxy_as_well_as_in_full(ict, source):
    """A held-out person's skin subdivided once (44.8k vertices, above `Options.proxy`): the answer carried back
    from a 20k-vertex proxy (its far skin decimated first, `proxy.far_first`) scores within 10 % of the
    full-resolution solve against the truth (the subdivided expressions, exact), the key shapes are float32, and
    the progress line names the proxy's stages."""
    import trimesh

    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.truth.groundtruth import identity_skin, relative_errors
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on

    skin = identity_skin(ict, ict_dir(), 2)
    flat = np.moveaxis(skin.deltas, 0, 1).reshape(skin.n_vertices, -1)
    v, f, attributes = trimesh.remesh.subdivide(skin.neutral, skin.faces, vertex_attributes={"d": flat})
    truth = np.moveaxis(attributes["d"].reshape(len(v), -1, 3), 1, 0)
    v = np.round(v, 8)  # as an OBJ file holds them: no face of the subdivision exactly flat with its neighbours
    avatar = BlendshapeModel(v, f, landmarks=landmarks_on(v, f, skin.landmark_positions()))
    movers = np.abs(truth).max(axis=(1, 2)) >= 1e-6
    stages = set()
    proxy, report = generate(avatar, source, progress=lambda stage, done, total: stages.add(stage))
    full, _ = generate(avatar, source, Options(proxy=None))
    assert 15_000 < report["avatar"]["proxy_vertices"] < 25_000 and {"carry", "transfer"} <= stages
    e_proxy = relative_errors(proxy.deltas, truth)[movers].mean()
    e_full = relative_errors(full.deltas, truth)[movers].mean()
    assert e_proxy <= 1.1 * e_full, (e_proxy, e_full)
    assert proxy.deltas.dtype == np.float32


def test_the_far_skin_is_decimated_first_and_meets_the_face_where_it_did(ict):
    """`proxy.far_first` on the ICT skin: the faces near the landmarks are kept as they were, the far ones are
    fewer, no vertex is new or moved (the result indexes the same vertices), and the skin has exactly the
    borders it had (the far region's border with the near one was locked)."""
    from rgbd_retarget.keyshapes.files.mesh_io import cleanup_report
    from rgbd_retarget.keyshapes.method.proxy import NEAR, far_first
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on

    skin, _ = ict.restricted(ict.surface_faces())
    v, f = skin.neutral, skin.faces
    points = landmarks_on(v, f, ict.landmark_positions()).positions(v, f)
    out = far_first(v, f, len(v) // 4, points)
    span = np.linalg.norm(points[19] - points[28])
    near = np.linalg.norm(v[:, None] - points[None], axis=2).min(axis=1) < NEAR * span
    near_faces = near[f].all(axis=1)
    assert 0.1 < near_faces.mean() < 0.9  # both regions are there to test
    kept = {tuple(face) for face in out.tolist()}
    assert all(tuple(face) in kept for face in f[near_faces].tolist())
    assert len(out) - near_faces.sum() < 0.5 * (~near_faces).sum()
    before, after = cleanup_report(v, f), cleanup_report(v, out)
    assert after["boundary_edges"] == before["boundary_edges"] and after["non_manifold_edges"] == 0
    assert after["components"] == before["components"]


def _strip(outer_x: float, seam_x: float, ys: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """A flat piece between an outer side (two corners) and a seam at x = `seam_x` with vertices at `ys`,
    triangulated as a fan, counter-clockwise seen from +z."""
    seam = [(seam_x, y, 0.0) for y in ys]
    v = np.array([(outer_x, 0.0, 0.0), (outer_x, 1.0, 0.0)] + seam)
    k = len(ys)
    if outer_x < seam_x:  # left of the seam: a fan from (outer, 0) through the seam up to (outer, 1)
        f = [(0, 2 + j, 3 + j) for j in range(k - 1)] + [(0, 1 + k, 1)]
    else:
        f = [(0, 3 + j, 2 + j) for j in range(k - 1)] + [(0, 1, 1 + k)]
    return v, np.array(f)


def test_two_slabs_with_different_seam_vertices_are_stitched_edge_to_edge():
    """Each side of a cut lacks one vertex the other has (as open3d's collapses leave them): the vertices both
    kept are welded, the strips between are zipped, and the two pieces make one square with no crack: its only
    border is the square's, every face still faces +z."""
    from rgbd_retarget.keyshapes.files.mesh_io import cleanup_report
    from rgbd_retarget.keyshapes.method.gradients import boundary_edges, face_normals
    from rgbd_retarget.keyshapes.method.slabs import stitch

    left, right = _strip(0.0, 0.5, [0, 0.5, 0.75, 1]), _strip(1.0, 0.5, [0, 0.25, 0.5, 1])
    points = np.array([(0.5, y, 0.0) for y in (0, 0.25, 0.5, 0.75, 1)])
    cut = {(0, 1): np.stack([points[:-1], points[1:]], axis=1)}  # the full-resolution cut's edges
    corners = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], float)
    rims = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)  # the square's own border
    v, f = stitch([left, right], cut, rims)
    assert len(v) == 2 + 2 + 5  # the square's corners and the five seam vertices, each once
    border, _ = boundary_edges(f)
    assert np.linalg.norm(v[border[:, 0]] - v[border[:, 1]], axis=1).sum() == pytest.approx(4.0)
    assert np.isclose(face_normals(v, f)[:, 2], 1).all()
    report = cleanup_report(v, f)
    assert report["non_manifold_edges"] == 0 and report["components"] == 1 and report["degenerate_faces"] == 0
    # a side whose seam lies farther off the cut than half its edges is not taken for it: the seam stays open,
    # and the caller is told so (it decimates the mesh whole)
    far_off = _strip(1.0, 0.8, [0, 0.25, 0.5, 1])
    assert stitch([left, far_off], cut, rims) is None


def test_a_face_decimated_in_slabs_is_one_surface_like_the_whole_ones(ict, monkeypatch):
    """The ICT skin to a quarter of its faces in four slabs (`SLAB_FACES` lowered for the test) on one core and on
    two: the same mesh both ways, stitched (not the whole pass it falls back to); as many faces as asked; one
    component, no non-manifold edge, the same openings as open3d's pass over the whole (the seams closed: no new
    border, the rims as long to 2 %), and its vertices as near the skin as the whole pass's."""
    from rgbd_retarget.keyshapes.files.mesh_io import cleanup_report
    from rgbd_retarget.keyshapes.method import slabs
    from rgbd_retarget.keyshapes.method.gradients import boundary_edges, vertex_components

    skin, _ = ict.restricted(ict.surface_faces())
    v, f = skin.neutral, skin.faces
    target = len(f) // 4
    whole = slabs.quadric(v, f, target)
    monkeypatch.setattr(slabs, "SLAB_FACES", len(f) // 4 + 1)
    one, two = slabs.decimated_in_slabs(v, f, target, cores=1), slabs.decimated_in_slabs(v, f, target, cores=2)
    assert slabs.slabs_of(v, f).max() == 3  # four slabs, none so thin that a vertex is in three
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])
    assert len(one[0]) != len(whole[0]) or not np.array_equal(one[0], whole[0])  # stitched, not decimated whole

    def openings(vertices, faces):
        border, _ = boundary_edges(faces)
        labels = vertex_components(np.c_[border, border[:, :1]], int(faces.max()) + 1)  # a rim's edges as faces
        return len(np.unique(labels[border[:, 0]])), np.linalg.norm(vertices[border[:, 0]] - vertices[border[:, 1]],
                                                                     axis=1).sum()

    report = cleanup_report(*one)
    assert report["non_manifold_edges"] == 0 and report["components"] == cleanup_report(v, f)["components"]
    assert abs(len(one[1]) - target) <= 0.01 * target
    (n_slabs, rim_slabs), (n_whole, rim_whole) = openings(*one), openings(*whole)
    assert n_slabs == n_whole == openings(v, f)[0] and abs(rim_slabs / rim_whole - 1) <= 0.02
    surface = Surface(v, f)
    off = [np.linalg.norm(surface.closest(m[0])[0] - m[0], axis=1).max() for m in (one, whole)]
    assert off[0] <= 1.5 * off[1] + 1e-9, off


def test_remeshing_leaves_the_answer_where_it_was(ict, source):
    """The cartoon of ICT identity 2 at full resolution and at 1/3 of its faces: at the coarse vertices, the coarse
    answer is as good as the full-resolution one sampled there (measured: 0.2035 both; the plain means over
    each mesh's own vertices, 0.180 and 0.204, differ because decimation keeps its vertices on the creases)."""
    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.truth.groundtruth import case, identity_skin, relative_errors
    from rgbd_retarget.keyshapes.truth.variants import sampled_at

    skin = identity_skin(ict, ict_dir(), 2)
    full, coarse = case(skin, "cartoon"), case(skin, "cartoon", 1 / 3)
    full_rig, _ = generate(full.avatar, source)
    coarse_rig, _ = generate(coarse.avatar, source)
    at_coarse = relative_errors(coarse_rig.deltas, coarse.truth)[coarse.movers].mean()
    at_full = relative_errors(sampled_at(full.avatar, full_rig.deltas, coarse.avatar.neutral), coarse.truth)
    assert abs(at_coarse / at_full[coarse.movers].mean() - 1) <= 0.1, (at_coarse, at_full[coarse.movers].mean())


@pytest.fixture(scope="module")
def whole_head(ict, source):
    """The whole ICT head as an avatar (skin, eyeballs, teeth, gums and tongue, lashes...), its own shapes the truth."""
    avatar = BlendshapeModel(ict.neutral, ict.faces, landmarks=ict.landmarks, part_names=ict.part_names,
                             vertex_part=ict.vertex_part)
    return generate(avatar, source)


def _part(ict, name):
    return ict.vertex_part == ict.part_names.index(name)


def test_lower_teeth_follow_the_jaw_rigidly(ict, whole_head):
    rig, report = whole_head
    teeth = _part(ict, "teeth")
    assert report["parts"]["teeth"] == {"jaw": 2204, "still": 2208}  # ICT's 16 lower and 16 upper teeth
    for name, bound in (("jawOpen", 0.1), ("jawLeft", 0.15)):
        i = ict.index(name)
        truth = ict.deltas[i, teeth]
        assert np.linalg.norm(rig.deltas[i, teeth] - truth) / np.linalg.norm(truth) < bound, name
    # the upper teeth stay with the skull, and no teeth move in a blink
    upper = teeth & (np.linalg.norm(ict.deltas[ict.index("jawOpen")], axis=1) < 1e-4)
    assert np.abs(rig.deltas[:, upper]).max() < 1e-9
    assert np.abs(rig.deltas[ict.index("eyeBlink_L"), teeth]).max() < 1e-4


def test_eyeballs_turn_rigidly_for_the_look_shapes_only(ict, whole_head):
    from scipy.spatial.transform import Rotation

    from rgbd_retarget.keyshapes.method.parts import EYE_LOOK_DEGREES

    rig, _ = whole_head
    left, right = _part(ict, "eyeball_left"), _part(ict, "eyeball_right")
    rest = ict.neutral[left]
    for name, axis in (("eyeLookUp_L", 1), ("eyeLookOut_L", 0)):
        moved = rest + rig.deltas[ict.index(name), left]
        centred = lambda x: x - x.mean(axis=0)  # noqa: E731
        turn, rssd = Rotation.align_vectors(centred(moved), centred(rest))
        assert rssd < 1e-6 * len(rest)  # rigid
        assert np.degrees(turn.magnitude()) == pytest.approx(EYE_LOOK_DEGREES[name[7:-2]], abs=0.5)
        front = rest[:, 2] > np.quantile(rest[:, 2], 0.9)  # the iris: up, and out (+x, the subject's left)
        assert rig.deltas[ict.index(name), left][front][:, axis].mean() > 2e-3
        assert np.abs(rig.deltas[ict.index(name), right]).max() == 0
    for name in ("jawOpen", "eyeBlink_L", "mouthSmile_L"):
        assert np.abs(rig.deltas[ict.index(name)][left | right]).max() == 0


def test_parts_that_touch_the_skin_do_not_tear(ict, whole_head):
    from rgbd_retarget.keyshapes.method.closest import Surface

    rig, report = whole_head
    assert report["parts"]["eyelashes_left"] == {"follow": 684}
    lashes = np.flatnonzero(_part(ict, "eyelashes_left"))
    skin = ict.faces[ict.surface_faces()]
    for name in ("eyeBlink_L", "eyeWide_L", "browInnerUp_L"):
        shape = ict.neutral + rig.deltas[ict.index(name)]
        before = np.linalg.norm(Surface(ict.neutral, skin).closest(ict.neutral[lashes])[0] - ict.neutral[lashes], axis=1)
        after = np.linalg.norm(Surface(shape, skin).closest(shape[lashes])[0] - shape[lashes], axis=1)
        root = before < np.quantile(before, 0.2)  # the lashes' roots, on the lid
        # left behind, the roots would be the lid's travel away (10 mm in a blink); following, they stay on it
        change = np.abs(after - before)[root]
        assert np.median(change) < 5e-5 and change.max() < 1e-3, (name, np.median(change), change.max())
