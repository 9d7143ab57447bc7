"""The key-shape generator: an avatar neutral + 51 landmarks in, the source's key shapes on the avatar out
(paper §4; the four steps of DESIGN.md). Everything runs in the avatar's frame after step 1; the rig comes back
in the avatar's own frame, units and vertex order."""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import PARTS, Landmarks, dlib
from rgbd_retarget.keyshapes.model import BlendshapeModel

from .align import align_to_source
from .closest import Surface, barycentric
from .cores import Beside, available_cores, runs, spread, zeros
from .correspondence import correspondences, vertex_samples
from .gradients import deformation_gradients, face_areas, gradient_operator, local_maps, polar_rotation, vertex_normals
from .landmark_motion import carried_motion, part_maps
from .parts import carried_jaw, face_parts, jaw_motion, part_motion, welded_model
from .proxy import carry_matrix, decimated
from .quality import shape_report
from .registration import PAPER_SCHEDULE, register
from .transfer import (PairedTargets, SampledTargets, Transfer, TransferWeights, far_weights, sampled_motion,
                       torn_faces)

METHODS = ("paper", "sumner")
# The carry's smoothing radius in source edges (`gradients.local_maps`). Against five rounds of averaging over
# neighbouring faces, which smooth a coarse mesh over a longer distance than a fine one, ICT identity 1 gained a
# little everywhere (mean error: unwarped 0.040 -> 0.038, squashed 0.098 -> 0.095, long muzzle 0.273 -> 0.269,
# at 1/3 of the faces 0.328 -> 0.322); the goat's jawOpen went from 18 flipped triangles to 3, Demosthenes' from
# 30 to 48 (of 33k, in the beard under the chin).
CARRY_RADIUS = 2.0


@dataclass
class Options:
    """Every knob of the pipeline, with the paper's values as defaults."""

    method: str = "paper"
    weights: TransferWeights = field(default_factory=TransferWeights)
    schedule: tuple = PAPER_SCHEDULE
    pair_distance: float = 5.0  # correspondences farther apart than this many source edge lengths are dropped
    min_edges_per_eye: float = 4.0  # up-sample until an eye is at least this many avatar edges wide
    max_upsample: int = 1  # each level quadruples the faces: one is enough for the landmarks to find a place
    proxy: int | None = 40_000  # a skin of more vertices is solved on a decimated proxy (`proxy.py`) of half as many
    parts: dict = field(default_factory=dict)  # part name -> one of parts.NAMED_KINDS: overrides the guess
    cores: int | None = None  # processes the work may be shared over (`cores.py`); None: every core there is

    def __post_init__(self):
        if self.method not in METHODS:
            raise InputError(f"unknown method {self.method!r}; use one of: {', '.join(METHODS)}")
        if self.method == "sumner":
            self.weights = TransferWeights.sumner()

    def processes(self) -> int:
        """How many processes the run may use: `cores`, or every core this process may run on."""
        return available_cores() if self.cores is None else max(1, self.cores)


def mean_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    e = vertices[faces] - vertices[np.roll(faces, 1, axis=1)]
    return float(np.linalg.norm(e, axis=2).mean())


def landmarks_on(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> Landmarks:
    """Surface landmarks at the points `(51,3)` of a mesh (each on its closest face)."""
    q, face = Surface(vertices, faces).closest(points)
    return Landmarks(face, barycentric(q, vertices[faces[face]]), -np.ones(len(points), dtype=np.int64))


def upsample(vertices, faces, options: Options, length_of_eye: float):
    """Midpoint subdivision (original vertices first) until an eye spans `min_edges_per_eye` edges."""
    levels = 0
    while levels < options.max_upsample and length_of_eye / mean_edge(vertices, faces) < options.min_edges_per_eye:
        import trimesh  # here, not above: a run that needs no up-sampling need not import it (0.3 s)

        vertices, faces = trimesh.remesh.subdivide(vertices, faces)
        levels += 1
    return vertices, faces, levels


def correspond(vertices: np.ndarray, faces: np.ndarray, registered: np.ndarray, landmark_faces: np.ndarray,
               landmarks: np.ndarray, source: "Source", options: Options):
    """Step 3 (eq. 14) and what the transfer needs of it, for the aligned avatar `(n,3)`, its registration
    `(n,3)` and its landmarks (faces `(51,)`, points `(51,3)`): the gradient operator G, the targets Ŝ, and the
    landmark motion `(k,51,3)`. Sumner's method pairs faces both ways; the paper's samples each registered
    vertex's closest valid source point and maps each face from the registered surface back to the avatar."""
    reach = options.pair_distance * source.length

    def paired() -> PairedTargets:
        pairs = correspondences(Surface(registered, faces), source.surface, reach)
        return PairedTargets(pairs, len(faces), source.gradients, projectors, options.weights)

    if options.method == "sumner":
        g, projectors = gradient_operator(vertices, faces)
        return g, paired(), source.landmark_motion  # Sumner's method has no landmark term: motion is unused
    # the local maps' heat step (a factorisation that holds Python's lock) is made beside the sampling
    fork = options.processes() > 1
    carry = zeros((len(faces), 3, 3), shared=fork)

    def make_carry():
        carry[:] = local_maps(registered, vertices, faces, radius=CARRY_RADIUS * source.length)

    with Beside(make_carry, fork=fork) as maps:
        g, projectors = gradient_operator(vertices, faces)
        sample, sampled, apart = vertex_samples(registered, vertex_normals(registered, faces), source.surface,
                                                source.model.n_vertices, reach)
        moved = sampled_motion(sample, source.model.deltas)
        jumps = torn_faces(faces, registered, moved, apart)
        maps.result()
    area = face_areas(vertices, faces) / source.area
    targets = SampledTargets(g, faces, moved, sampled, jumps, carry, area, options.weights, paired)
    priors = {part: carry[landmark_faces[idx]].mean(axis=0) for part, idx in PARTS.items()}
    return g, targets, carried_motion(part_maps(source.landmarks, landmarks, priors), source.landmark_motion,
                                      source.landmarks, landmarks)


class Source:
    """The source model prepared for transfer: its skin surface, landmark motion, and (on first use, or at
    `prepare`) its jaw's motion and the gradients of every key shape."""

    def __init__(self, model: BlendshapeModel):
        if model.landmarks is None or model.n_shapes == 0:
            raise InputError("the source model needs landmarks and key shapes (use the ICT-FaceKit folder)")
        self.model = model
        self.faces = model.faces[model.surface_faces()]
        self.surface = Surface(model.neutral, self.faces)
        self.length = mean_edge(model.neutral, self.faces)
        self.landmarks = model.landmark_positions()
        self.area = float(face_areas(model.neutral, self.faces).mean())
        self.landmark_motion = model.landmark_deltas()

    def prepare(self) -> "Source":
        """Compute now what is otherwise made on first use, so that copies of it (in a batch's workers) need not."""
        self.jaw, self.gradients, self.surface.mean_edge  # noqa: B018 (cached properties)
        return self

    @cached_property
    def jaw(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The rigid motion of the source's jaw in each key shape (`parts.jaw_motion`)."""
        return jaw_motion(self.model)

    @cached_property
    def gradients(self) -> np.ndarray:
        """Deformation gradients `(k, m, 3, 3)` of every key shape on the skin faces (eq. 7)."""
        return deformation_gradients(self.model.neutral, self.model.neutral + self.model.deltas, self.faces)


def _part_report(avatar: BlendshapeModel, kind: np.ndarray) -> dict:
    """Vertices of each kind per named part, e.g. ``{"teeth": {"jaw": 2200, "still": 2212}}``."""
    out = {}
    for k, name in enumerate(avatar.part_names):
        kinds, counts = np.unique(kind[avatar.vertex_part == k].astype(str), return_counts=True)
        if len(kinds):
            out[name] = {str(a): int(b) for a, b in zip(kinds, counts)}
    return out


def generate(avatar: BlendshapeModel, source: Source | BlendshapeModel, options: Options | None = None,
             progress=None, made=None) -> tuple[BlendshapeModel, dict]:
    """The avatar's key shapes (one per source shape, same names) and a report of timings and quality.

    `progress(stage, done, total)` is called as work proceeds; `made(rig)` once the shapes are made, before the
    report on them (`retarget keyshapes` starts writing the file there).
    """
    with ExitStack() as beside:  # work forked beside the run's own, stopped where the run fails
        return _generate(avatar, source, options or Options(), progress, made, beside)


def _generate(avatar: BlendshapeModel, source: Source | BlendshapeModel, options: Options, progress, made,
              beside: ExitStack) -> tuple[BlendshapeModel, dict]:
    say = progress or (lambda *a: None)
    timings = {}
    clock = time.perf_counter()

    def lap(stage):
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(timings.get(stage, 0.0) + now - clock, 4)
        clock = now

    if not isinstance(source, Source):
        source = Source(source)
    lap("source")
    if avatar.landmarks is None:
        raise InputError("the avatar has no landmarks; give a landmark file with --landmarks")
    avatar.check_finite("avatar")
    avatar.landmarks.validate(avatar.n_vertices, len(avatar.faces), "avatar landmarks")
    unknown = sorted(set(options.parts) - set(avatar.part_names))
    if unknown:
        raise InputError(f"no part named {unknown[0]!r} in the avatar; its parts are: {', '.join(avatar.part_names)}")

    # Seams joined, then the face's skin only: the other parts (eyeballs, teeth, a hat) move by kind below, and
    # landmarks on what rides on the skin (a brow strip, an eyeline) are carried onto it.
    say("seams", 0, 1)
    neutral, all_faces, weld, vertex_part = welded_model(avatar)
    given = Landmarks(avatar.landmarks.face, avatar.landmarks.bary, -np.ones(len(avatar.landmarks.face), int))
    found = face_parts(neutral, all_faces, given, avatar.part_names, vertex_part, options.parts)
    comp_faces = np.flatnonzero(found.skin[all_faces].all(axis=1))
    used = np.flatnonzero(found.skin)
    remap = np.full(len(neutral), -1)
    remap[used] = np.arange(len(used))
    faces = remap[all_faces[comp_faces]]
    face_pos = np.full(len(all_faces), -1)
    face_pos[comp_faces] = np.arange(len(comp_faces))
    marks = Landmarks(face_pos[found.landmarks.face], found.landmarks.bary, found.landmarks.vertex)
    points = found.landmarks.positions(neutral, all_faces)

    # Step 1: rescale (eq. 9) and align by the landmarks.
    sim = align_to_source(neutral[used], points, source.model.neutral[source.model.surface], source.landmarks)
    vertices = sim.apply(neutral[used])
    aligned_points = sim.apply(points)
    eye = np.linalg.norm(aligned_points[dlib(36)] - aligned_points[dlib(39)]) + np.linalg.norm(
        aligned_points[dlib(42)] - aligned_points[dlib(45)])
    full = None
    if options.proxy is not None and len(vertices) > options.proxy:
        lap("align")
        full = vertices, faces
        say("proxy", 0, 1)
        vertices, faces = decimated(vertices, faces, options.proxy // 2, aligned_points, options.processes())
        say("proxy", 1, 1)
        marks = landmarks_on(vertices, faces, aligned_points)
        lap("proxy")
    n_original = len(vertices)
    vertices, faces, levels = upsample(vertices, faces, options, eye / 2)
    if levels:
        marks = landmarks_on(vertices, faces, aligned_points)
    if full is not None:
        # the carry's closest points need only the proxy: found beside steps 2-4 (0.9 s of them at 714k vertices)
        carrying = beside.enter_context(Beside(lambda proxy=(vertices, faces): carry_matrix(*proxy, *full),
                                               fork=options.processes() > 1))
    lmat = marks.matrix(faces, len(vertices))
    lap("align")

    # Step 2: non-rigid registration onto the source skin (eqs. 10-13).
    registered = register(vertices, faces, lmat, source.landmarks, source.surface, source.length, options.schedule,
                          progress=lambda i, n: say("register", i, n))
    lap("register")

    # Step 3: correspondences (eq. 14).
    g, targets, motion = correspond(vertices, faces, registered, marks.face, aligned_points, source, options)
    lap("correspond")

    # Step 4: the transfer system, factorised once (eqs. 15-19).
    transfer = Transfer(g, faces, lmat, targets, source.length, options.weights,
                        anchor=far_weights(vertices, aligned_points))
    lap("factorise")
    k = source.model.n_shapes
    solved = transfer.solve(motion, progress=lambda i, n: say("transfer", i, n), cores=options.processes())
    lap("transfer")

    # The other parts: eyeballs turn, the lower teeth follow the chin, what touches the skin follows it.
    everything = sim.apply(neutral)
    kind = found.kind
    shares = runs(k, options.processes())
    # back into the avatar's frame: where only the skin moves, on the solved shapes (a proxy's 20k vertices rather
    # than a scan's 714k: 0.2 s); otherwise after the parts have moved, in the frame they move in
    early = found.skin.all()
    if early:
        solved = np.stack([sim.inverse_vectors(d) for d in solved])
    # float32, as every rig file is: the deltas' rounding (1e-7 of a shape's motion) is far under the method's error
    aligned = zeros((k, len(neutral), 3), shared=full is not None and len(shares) > 1, dtype=np.float32)
    if full is None:
        aligned[:, used] = solved[:, :n_original]
    else:
        carry = carrying.result()

        def carry_run(run):
            for i in run:  # a shape at a time: no (k, n, 3) array beyond the output
                aligned[i, used] = carry @ solved[i]
                if run is shares[0]:
                    say("carry", i + 1, k)

        spread(carry_run, shares)
        say("carry", k, k)
        lap("carry")
    if not found.skin.all():
        maps = part_maps(source.landmarks, aligned_points, {part: np.eye(3) for part in PARTS})
        eyes = {side: polar_rotation(maps[f"eye_{side}"]).T for side in ("left", "right")}
        aligned = part_motion(everything, all_faces, kind, aligned, source.model.names, aligned_points, eyes,
                              carried_jaw(source.jaw, source.landmarks, maps["mouth"], aligned_points))
    kind = kind[weld]
    # every copy of a seam vertex moves as one; back into the avatar's frame a shape at a time, in place
    deltas = aligned if np.array_equal(weld, np.arange(len(weld))) else aligned[:, weld]
    if not early:
        for d in deltas:
            d[:] = sim.inverse_vectors(d)
    lap("parts")
    if not np.isfinite(deltas).all():
        raise InputError("the transfer produced non-finite vertices; check the avatar mesh (retarget info)")

    rig = avatar.with_shapes(deltas, source.model.names)
    if made is not None:
        made(rig)
    say("report", 0, 1)
    report = {
        "method": options.method,
        "weights": asdict(options.weights),
        "avatar": {"vertices": avatar.n_file_vertices, "loaded_vertices": avatar.n_vertices,
                   "faces": len(avatar.faces), "face_part_vertices": int(len(used)),
                   "upsample_levels": levels, "scale_to_source": sim.scale,
                   "proxy_vertices": None if full is None else int(n_original)},
        "unpaired_faces": int((~targets.paired).sum()),
        "faces_across_a_jump": int(targets.jumps.sum()),
        "parts": _part_report(avatar, kind),
        "timings_s": timings,
        "per_shape_ms": round(1000 * timings["transfer"] / k, 2),
        "shapes": shape_report(rig, source.model, options.processes()),
    }
    lap("report")  # `report` holds the same dict, so this last lap shows in it too
    return rig, report
