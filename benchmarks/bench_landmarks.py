"""Landmarks, placed two ways. `auto`: error of the automatic landmarks against the ICT head's own landmarks
(placed by its authors), as a fraction of the inter-ocular distance, the head turned away from the camera's axes,
and the time of the view search; then other ICT faces and avatars laid out as artists export them. `five`: the
46 other points placed from the five a user clicks (`retarget landmarks fit`) on every avatar with landmarks
placed by hand or by construction (the goat, the statues, heads that are not human), against those, in eye
spans (outer corner to outer corner); and the key shapes made from them beside those made from the hand-placed.

    python benchmarks/bench_landmarks.py [auto|five|big]   (default: all three; big: the fit on a scan's size)
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import machine, private_cache

private_cache()
machine()
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from avatar_files import BIG_EYED, SNOUTED, build, creature_parts, game_character, vroid_parts  # noqa: E402

from rgbd_retarget.app.avatars.landmarks_auto import find_landmarks  # noqa: E402
from rgbd_retarget.app.avatars.landmarks_fit import FIVE, fit_landmarks  # noqa: E402
from rgbd_retarget.app.avatars.verbs import automatic  # noqa: E402
from rgbd_retarget.app.data import avatar_path, ict_dir  # noqa: E402
from rgbd_retarget.keyshapes.files.model_io import load_model  # noqa: E402
from rgbd_retarget.keyshapes.files.vrm import head_focus  # noqa: E402
from rgbd_retarget.keyshapes.landmarks import NAMES, Landmarks, dlib, load_landmarks  # noqa: E402
from rgbd_retarget.keyshapes.method.parts import face_parts, welded_model  # noqa: E402
from rgbd_retarget.keyshapes.method.pipeline import Source, generate, landmarks_on  # noqa: E402
from rgbd_retarget.keyshapes.method.quality import blink_ratio, jaw_ratio  # noqa: E402
from rgbd_retarget.keyshapes.model import BlendshapeModel  # noqa: E402
from rgbd_retarget.keyshapes.source.ict import load_ict, with_identity  # noqa: E402
from rgbd_retarget.keyshapes.truth.groundtruth import WARPS, case, identity_skin, relative_errors  # noqa: E402
from rgbd_retarget.keyshapes.truth.variants import skin_avatar  # noqa: E402
from rgbd_retarget.render.context import headless_context  # noqa: E402

HAND = Path(__file__).resolve().parents[1] / "tests" / "landmarks"


def auto():
    skin = skin_avatar(load_ict(ict_dir()))
    ctx = headless_context()
    for name, turn in (("facing +z", np.eye(3)), ("facing +x", np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])),
                       ("lying on its back", np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]))):
        avatar = BlendshapeModel(skin.neutral @ turn.T, skin.faces)
        t = time.perf_counter()
        found = find_landmarks(ctx, avatar)
        seconds = time.perf_counter() - t
        got = found.landmarks.positions(avatar.neutral, avatar.faces)
        true = skin.landmark_positions() @ turn.T
        err = np.linalg.norm(got - true, axis=1) / np.linalg.norm(true[dlib(36)] - true[dlib(45)])
        print(f"ICT head {name:18s} error / inter-ocular: median {np.median(err):.3f}, mean {err.mean():.3f}, "
              f"worst {err.max():.3f}; detector score {found.score:.2f}; {seconds:.1f} s")

    # Other faces than ICT's generic one (ICT identities), with eye sockets but no eyeballs: the lid points' rays
    # pass through the slit; how far from the lid margin they land, in eye widths.

    model = load_ict(ict_dir())
    lids = [dlib(i) for i in (37, 38, 40, 41, 43, 44, 46, 47)]
    for identity in (0, 1, 3, 9):
        person = with_identity(model, ict_dir(), identity)
        keep = [person.part_names.index(p) for p in ("face", "head_and_neck", "eye_socket_left", "eye_socket_right")]
        head, _ = person.restricted(np.flatnonzero(np.isin(person.vertex_part[person.faces], keep).all(axis=1)))
        found, marks, _ = automatic(ctx, BlendshapeModel(head.neutral, head.faces))
        true = person.landmark_positions()
        for way, m in (("cast", found.landmarks), ("placed from the five", marks)):
            got = m.positions(head.neutral, head.faces)
            err = np.linalg.norm(got - true, axis=1)
            print(f"identity {identity}, empty sockets, {way:20s}: lid points off the lid by median "
                  f"{np.median(err[lids]) / np.linalg.norm(true[dlib(36)] - true[dlib(39)]):.2f}, worst "
                  f"{err[lids].max() / np.linalg.norm(true[dlib(36)] - true[dlib(39)]):.2f} eye widths; all 51 "
                  f"median {np.median(err) / np.linalg.norm(true[dlib(36)] - true[dlib(45)]):.3f} inter-ocular")

    # Avatars laid out as artists export them (tests/avatar_files.py), the user's path (`retarget landmarks auto`):
    # error against the landmarks made with them, and how many land on a part that is not the face's.
    source = Source(model)
    with tempfile.TemporaryDirectory() as folder:
        vroid, vroid_truth = build(model, Path(folder), "vrm1", vroid_parts(model), "vroid")
        character, points = game_character(model, folder)
        for name, path in (("VRoid-like VRM 1.0", vroid), ("low-poly game character", character)):
            avatar = load_model(path)
            t = time.perf_counter()
            found, marks, _ = automatic(ctx, avatar, head_focus(path))
            seconds = time.perf_counter() - t
            if path == vroid:
                truth = load_landmarks(vroid_truth, avatar.faces, avatar.n_vertices)
            else:
                truth = landmarks_on(avatar.neutral, avatar.faces, points)
            true = truth.positions(avatar.neutral, avatar.faces)
            vertices, faces, _, part = welded_model(avatar)
            kind = face_parts(vertices, faces, marks, avatar.part_names, part, refuse=False).kind
            for way, m in (("cast", found.landmarks), ("placed from the five", marks)):
                err = np.linalg.norm(m.positions(avatar.neutral, avatar.faces) - true, axis=1) / \
                    np.linalg.norm(true[dlib(36)] - true[dlib(45)])
                off = int(np.isin(kind[faces[m.face, 0]].astype(str), ["eye_left", "eye_right", "jaw"]).sum()
                          + (kind[faces[m.face, 0]] == "still").sum())
                b, o, j = rig_figures(avatar, m, truth, source)[:3]
                print(f"{name:24s} {way:20s} error / inter-ocular: median {np.median(err):.3f}, worst "
                      f"{err.max():.3f}; {off} of 51 on an eyeball, iris, tooth, tongue or off the face; blinks "
                      f"{b[0]:.2f}/{b[1]:.2f} ({o[0]:.2f}/{o[1]:.2f}), jaw {j:.2f}", flush=True)
            print(f"{name:24s} {seconds:.1f} s (detection, casting and placing)")


def given_five(truth: Landmarks, more=()) -> Landmarks:
    """The partial landmarks a user gives: the five of `truth` (and the dlib points `more`), the others not given."""
    return truth.only(list(FIVE) + [dlib(i) for i in more])


def five_avatars(model, folder: Path):
    """(name, avatar, truth landmarks): the goat and the statues with their hand-placed landmarks, and heads made
    here with theirs by construction (tests/avatar_files.py)."""
    for name in ("goathead", "demosthenes", "nefertiti"):
        avatar = load_model(avatar_path(name))
        yield name, avatar, load_landmarks(HAND / f"{name}.json", avatar.faces, avatar.n_vertices)
    for name, head in (("snout, side-facing eyes", creature_parts(model, SNOUTED)),
                       ("big-eyed cartoon", creature_parts(model, BIG_EYED)), ("VRoid-like", vroid_parts(model))):
        path, marks = build(model, folder / name.split(",")[0].replace(" ", "-"), "glb", head, "head")
        avatar = load_model(path)
        yield name, avatar, load_landmarks(marks, avatar.faces, avatar.n_vertices)
    path, points = game_character(model, folder, SNOUTED)
    avatar = load_model(path)
    skin = np.flatnonzero(avatar.vertex_part[avatar.faces[:, 0]] == avatar.part_names.index("skin"))
    marks = landmarks_on(avatar.neutral, avatar.faces[skin], points)
    yield "low-poly creature", avatar, Landmarks(skin[marks.face], marks.bary, marks.vertex)


def rig_figures(avatar, marks, truth, source):
    """Blink gaps (L, R), the other eye's gap on each blink (L, R), jawOpen's opening, all measured at the
    `truth` landmarks of the rig made from `marks`."""
    rig, _ = generate(BlendshapeModel(avatar.neutral, avatar.faces, landmarks=marks, part_names=avatar.part_names,
                                      vertex_part=avatar.vertex_part), source)
    rig.landmarks = truth
    blink = (blink_ratio(rig, "eyeBlink_L", "L"), blink_ratio(rig, "eyeBlink_R", "R"))
    other = (blink_ratio(rig, "eyeBlink_R", "L"), blink_ratio(rig, "eyeBlink_L", "R"))
    return blink, other, jaw_ratio(rig), rig


def five():
    model = load_ict(ict_dir())
    source = Source(model)
    print("\nFrom five given points (outer eye corners, nose tip, mouth corners): the other 46 against the hand-placed"
          " (or constructed), in eye spans; key shapes from each, measured at the hand-placed points")
    print(f"{'avatar':24s} {'median':>6s} {'p90':>5s} {'worst':>5s}  {'worst point':32s} {'fit s':>5s}  "
          f"{'blink L/R (other open)':>27s} {'jaw':>5s}  from the hand-placed")
    with tempfile.TemporaryDirectory() as folder:
        for name, avatar, truth in five_avatars(model, Path(folder)):
            times = []
            for _ in range(3):
                t = time.perf_counter()
                fitted = fit_landmarks(avatar, model, given_five(truth))
                times.append(time.perf_counter() - t)
            true, got = (m.positions(avatar.neutral, avatar.faces) for m in (truth, fitted.landmarks))
            rest = np.setdiff1d(np.arange(51), FIVE)
            err = np.linalg.norm(got - true, axis=1)[rest] / np.linalg.norm(true[dlib(36)] - true[dlib(45)])
            worst = rest[np.argmax(err)]
            figures = [rig_figures(avatar, m, truth, source)[:3] for m in (fitted.landmarks, truth)]
            (b, o, j), (hb, ho, hj) = figures
            print(f"{name:24s} {np.median(err):6.3f} {np.percentile(err, 90):5.3f} {err.max():5.3f}  "
                  f"{NAMES[worst][:32]:32s} {np.median(times):5.2f}  {b[0]:5.2f}/{b[1]:5.2f} ({o[0]:4.2f}/{o[1]:4.2f})"
                  f" {j:5.2f}  {hb[0]:5.2f}/{hb[1]:5.2f} ({ho[0]:4.2f}/{ho[1]:4.2f}) {hj:5.2f}", flush=True)
    print("\nthe goat with more given: the inner eye corners too (seven), and the inner lips' middles (nine)")
    goat = load_model(avatar_path("goathead"))
    truth = load_landmarks(HAND / "goathead.json", goat.faces, goat.n_vertices)
    for more in ((39, 42), (39, 42, 62, 66)):
        given = given_five(truth, more)
        fitted = fit_landmarks(goat, model, given)
        true, got = (m.positions(goat.neutral, goat.faces) for m in (truth, fitted.landmarks))
        rest = np.flatnonzero(~given.given)
        err = np.linalg.norm(got - true, axis=1)[rest] / np.linalg.norm(true[dlib(36)] - true[dlib(45)])
        b, o, j = rig_figures(goat, fitted.landmarks, truth, source)[:3]
        print(f"  {len(FIVE) + len(more)} given: median {np.median(err):.3f}, worst {err.max():.3f}; blink "
              f"{b[0]:.2f}/{b[1]:.2f} ({o[0]:.2f}/{o[1]:.2f}), jaw {j:.2f}", flush=True)
    print("\nthe truth benchmark's warps (ICT identity 1, skin): mean relative error of the key shapes from the "
          "landmarks fitted from five, over that from the avatar's own")
    skin = identity_skin(model, ict_dir(), 1)
    for warp in WARPS:
        c = case(skin, warp)
        fitted = fit_landmarks(c.avatar, model, given_five(c.avatar.landmarks))
        errors = []
        for marks in (fitted.landmarks, c.avatar.landmarks):
            rig, _ = generate(BlendshapeModel(c.avatar.neutral, c.avatar.faces, landmarks=marks), source)
            errors.append(relative_errors(rig.deltas, c.truth)[c.movers].mean())
        print(f"  {warp:22s} fitted {errors[0]:.3f}, own {errors[1]:.3f}: {100 * (errors[0] / errors[1] - 1):+.1f} %",
              flush=True)


def big():
    """A scan's size: Nefertiti (35k vertices) subdivided to 140k and 560k, her five hand-placed points given, the
    fit's time (median of three) and its points against her hand-placed ones (on the subdivided surface, the same
    places)."""
    import trimesh

    model = load_ict(ict_dir())
    avatar = load_model(avatar_path("nefertiti"))
    truth = load_landmarks(HAND / "nefertiti.json", avatar.faces, avatar.n_vertices)
    true = truth.positions(avatar.neutral, avatar.faces)
    span = np.linalg.norm(true[dlib(36)] - true[dlib(45)])
    print("\nA big face: Nefertiti subdivided, from her five (the fit cuts a face over 40k vertices to 2 eye spans "
          "around the five, then decimates it to 40k)")
    v, f = avatar.neutral, avatar.faces
    for level in range(3):
        if level:
            v, f = trimesh.remesh.subdivide(v, f)
        head = BlendshapeModel(v, f)
        given = landmarks_on(v, f, true).only(list(FIVE))
        times = []
        for _ in range(3):
            t = time.perf_counter()
            fitted = fit_landmarks(head, model, given)
            times.append(time.perf_counter() - t)
        err = np.linalg.norm(fitted.landmarks.positions(v, f) - true, axis=1) / span
        print(f"  {len(v):7d} vertices: fit {np.median(times):5.1f} s; median {np.median(err):.3f}, worst "
              f"{err.max():.3f} eye spans", flush=True)


if __name__ == "__main__":
    which = sys.argv[1:] or ["auto", "five", "big"]
    for step in which:
        {"auto": auto, "five": five, "big": big}[step]()
