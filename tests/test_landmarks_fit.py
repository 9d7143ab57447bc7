"""Landmarks from five (`retarget landmarks fit`), on heads that are not human, the way a user runs it: five
points given in a landmark file of the usual scheme (null for the other 46), the other points placed, then key
shapes made from them."""

import json
from pathlib import Path

import numpy as np
import pytest

from rgbd_retarget.app.cli import main
from rgbd_retarget.app.data import avatar_path
from rgbd_retarget.keyshapes import load_landmarks
from rgbd_retarget.keyshapes.files.model_io import load_model
from rgbd_retarget.keyshapes.landmarks import NAMES, dlib
from rgbd_retarget.keyshapes.method.quality import blink_ratio, jaw_ratio

from avatar_files import SNOUTED, build, creature_parts

FIVE = [dlib(i) for i in (36, 45, 30, 48, 54)]


@pytest.fixture(scope="module")
def snouted(ict, tmp_path_factory):
    """A head with a long snout and side-facing eyes (eyeballs and teeth as pieces of their own, the skin's UVs
    cut down the back), its landmarks by construction, and the five a user gives as a partial file."""
    folder = tmp_path_factory.mktemp("snouted")
    path, marks = build(ict, folder, "glb", creature_parts(ict, SNOUTED), "snouted")
    doc = json.loads(marks.read_text())
    doc["points"] = [p if i in FIVE else None for i, p in enumerate(doc["points"])]
    given = folder / "five.json"
    given.write_text(json.dumps(doc))
    return path, marks, given


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_five_points_place_the_rest_and_make_key_shapes(snouted, tmp_path, capsys):
    path, truth_file, given = snouted
    out = tmp_path / "landmarks.json"
    code, printed, _ = run(capsys, "landmarks", "fit", path, "--given", given, "-o", out, "--preview",
                           tmp_path / "fit.png")
    assert code == 0 and "51 landmarks (5 given, 46 placed" in printed, printed
    avatar = load_model(path)
    truth = load_landmarks(truth_file, avatar.faces, avatar.n_vertices)
    fitted = load_landmarks(out, avatar.faces, avatar.n_vertices)
    true, got = (m.positions(avatar.neutral, avatar.faces) for m in (truth, fitted))
    span = np.linalg.norm(true[dlib(36)] - true[dlib(45)])
    err = np.linalg.norm(got - true, axis=1) / span
    assert err[FIVE].max() < 1e-9  # the given points stay as given
    rest = np.setdiff1d(np.arange(51), FIVE)
    assert np.median(err[rest]) < 0.10, sorted(zip(err[rest].round(3), np.array(NAMES)[rest]))[-5:]
    confidence = np.array([p["confidence"] for p in json.loads(out.read_text())["points"]])
    assert (confidence[FIVE] == 1).all() and (0 < confidence[rest]).all() and (confidence[rest] < 1).all()
    assert (tmp_path / "fit.png").stat().st_size > 20_000
    # the key shapes from them, beside those from the constructed landmarks, measured at those: each blink
    # shuts its own eye and leaves the other open, the jaw opens as far
    rigs = []
    for name, marks in (("fitted", out), ("constructed", truth_file)):
        rig = tmp_path / f"{name}.glb"
        code, printed, _ = run(capsys, "keyshapes", path, "--landmarks", marks, "-o", rig)
        assert code == 0, printed
        rigs.append(load_model(rig))
        rigs[-1].landmarks = load_landmarks(truth_file, rigs[-1].faces, rigs[-1].n_vertices)
    made, hand = rigs
    for side, other in (("L", "R"), ("R", "L")):
        assert blink_ratio(made, f"eyeBlink_{side}", side) <= 0.2
        assert blink_ratio(made, f"eyeBlink_{side}", other) >= 0.9
    assert abs(jaw_ratio(made) / jaw_ratio(hand) - 1) < 0.1


def fit_from_hand_five(name: str, tmp_path, capsys):
    """`retarget landmarks fit` on a sample avatar from the five of its hand-placed landmarks: (its path, the
    hand-placed file, the five's file, the fitted file, the command's (code, stdout, stderr))."""
    path, hand = avatar_path(name), Path(__file__).parent / "landmarks" / f"{name}.json"
    doc = json.loads(hand.read_text())
    doc["points"] = [p if i in FIVE else None for i, p in enumerate(doc["points"])]
    given, out = tmp_path / "five.json", tmp_path / "landmarks.json"
    given.write_text(json.dumps(doc))
    return path, hand, given, out, run(capsys, "landmarks", "fit", path, "--given", given, "-o", out)


def rigs_from(path, landmark_files, measured_at, tmp_path, capsys) -> list:
    """`retarget keyshapes` on the avatar at `path` from each landmark file, the rigs loaded with the landmarks
    of `measured_at` (the hand-placed) to measure them at."""
    rigs = []
    for marks in landmark_files:
        rig = tmp_path / f"{marks.stem}.npz"
        assert run(capsys, "keyshapes", path, "--landmarks", marks, "-o", rig)[0] == 0
        rigs.append(load_model(rig))
        rigs[-1].landmarks = load_landmarks(measured_at, rigs[-1].faces, rigs[-1].n_vertices)
    return rigs


def test_a_closed_mouth_opens_as_from_the_hand_placed(tmp_path, capsys):
    """A statue's lips meet with no opening between them: the fitted inner lips lie on the two lips' own faces
    of the crease (upper above lower), and the jaw made from them opens as far as from the hand-placed points.
    Its carved eyes have no opening either: their lids, opened as the source's, shut on each blink without
    being pushed far through (from the lids as registered: -0.23 on the left)."""
    path, hand, given, out, (code, _, _) = fit_from_hand_five("demosthenes", tmp_path, capsys)
    assert code == 0
    rigs = rigs_from(path, (out, hand), hand, tmp_path, capsys)
    avatar = load_model(path)
    got = load_landmarks(out, avatar.faces, avatar.n_vertices).positions(avatar.neutral, avatar.faces)
    up = got[[dlib(36), dlib(45)]].mean(axis=0) - got[[dlib(48), dlib(54)]].mean(axis=0)
    for upper, lower in ((61, 67), (62, 66), (63, 65)):
        assert (got[dlib(upper)] - got[dlib(lower)]) @ up > 0, (upper, lower)
    made, by_hand = (jaw_ratio(rig) for rig in rigs)
    assert abs(made / by_hand - 1) < 0.1, (made, by_hand)  # before: 0.28 against 0.33, both lips on one spot
    for side in "LR":
        assert -0.15 <= blink_ratio(rigs[0], f"eyeBlink_{side}", side) <= 0.2, side


def test_points_carried_off_their_part_are_put_by_it_and_named_to_check(ict, tmp_path, capsys):
    """The goat's eyes face the sides and have no opening: the registration carries their inner corners to the
    back of its head (0.81 and 0.99 eye spans from the hand-placed) while the other lid points land near the
    hand-placed ones. They are put where the rest of their eye puts them, their confidence says they were, and
    the command names them (and only them) for the user to check. Then the key shapes from the points."""
    path, hand, given, out, (code, printed, _) = fit_from_hand_five("goathead", tmp_path, capsys)
    assert code == 0, printed
    avatar = load_model(path)
    true, got = (load_landmarks(m, avatar.faces, avatar.n_vertices).positions(avatar.neutral, avatar.faces)
                 for m in (hand, out))
    err = np.linalg.norm(got - true, axis=1) / np.linalg.norm(true[dlib(36)] - true[dlib(45)])
    confidence = np.array([p["confidence"] for p in json.loads(out.read_text())["points"]])
    far = {dlib(39), dlib(42)}
    assert err[list(far)].max() < 0.2 and err.max() < 0.5, sorted(zip(err.round(2), NAMES))[-4:]
    from rgbd_retarget.app.avatars.landmarks_fit import EYES

    for (a, b), lids in EYES:
        # the lids of an eye with no opening are held as far apart as the source's for its width (ICT's 0.31,
        # the hand-placed 0.29 and 0.54): as registered they closed up to 0.13 and 0.24
        opening = np.mean([np.linalg.norm(got[dlib(u)] - got[dlib(v)]) for u, v in lids])
        assert opening > 0.2 * np.linalg.norm(got[dlib(a)] - got[dlib(b)]), (a, opening)
    assert set(np.flatnonzero(confidence < 0.3)) == far, confidence.round(2)
    assert "2 below 0.3, check: right eye inner corner (dlib 39), left eye inner corner (dlib 42))" in printed
    # its mouth opens under the muzzle, the lower lip facing down behind the upper: placed by the crease where the
    # lips meet (the registration put the lower inner lips on the upper lip), the jaw made from the fitted points
    # opens as far as from the hand-placed (from the registered lips: 0.28 against 0.93)
    rigs = rigs_from(path, (out, hand), hand, tmp_path, capsys)
    made, by_hand = (jaw_ratio(rig) for rig in rigs)
    assert abs(made / by_hand - 1) < 0.15, (made, by_hand)
    for side, other in (("L", "R"), ("R", "L")):  # each blink shuts its eye (before: 0.45 of the right one's gap
        # left, the inner corners at the back of the head) and leaves the other open
        assert blink_ratio(rigs[0], f"eyeBlink_{side}", side) <= 0.2, side
        assert blink_ratio(rigs[0], f"eyeBlink_{side}", other) >= 0.9
    # the picker's "place the rest" names the same two
    from rgbd_retarget.app.avatars.picker import Picker
    from rgbd_retarget.render.context import headless_context

    five = load_landmarks(given, avatar.faces, avatar.n_vertices, avatar.file_vertices, partial=True)
    picker = Picker(headless_context(), avatar, ict, tmp_path / "picked.json", five)
    assert picker.place_rest()["check"] == [NAMES[dlib(39)], NAMES[dlib(42)]]
    assert picker.state()["doubted"] == [dlib(39), dlib(42)]  # drawn red until dragged; undone with the fit
    view = dict(yaw=-60.0, pitch=0.0, zoom=1.0, w=480, h=480)
    picker.place(dlib(42), **view, u=240.0, v=240.0)
    assert picker.state()["doubted"] == [dlib(39)]
    picker.undo()
    assert picker.state()["doubted"] == [dlib(39), dlib(42)]


def _swap(points, a, b):
    points[dlib(a)], points[dlib(b)] = points[dlib(b)], points[dlib(a)]


@pytest.mark.parametrize("change,message", [
    (lambda p: p.__setitem__(dlib(30), None), r"needs at least .*; missing: .*\(dlib 30\)$"),
    (lambda p: p.__setitem__(dlib(48), {"face": 10 ** 7, "bary": [1, 0, 0]}), r"names face 10000000.*place it on"),
    (lambda p: p.__setitem__(dlib(54), dict(p[dlib(48)])), r"\(dlib 48\) and .*\(dlib 54\) are the same point"),
    (lambda p: _swap(p, 36, 45), r"eye corners are given for the wrong sides.*swap dlib 36 and 45"),
])
def test_bad_given_points_are_one_line(snouted, tmp_path, capsys, change, message):
    import re

    path, _, given = snouted
    doc = json.loads(given.read_text())
    change(doc["points"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    out = tmp_path / "landmarks.json"
    code, _, err = run(capsys, "landmarks", "fit", path, "--given", bad, "-o", out)
    assert code == 2 and len(err.strip().splitlines()) == 1 and re.search(message, err), err
    assert not out.exists()


def test_a_big_face_is_fitted_on_its_neighbourhood_as_the_small_one(ict):
    """A scan's size: over 40k vertices the face's piece is cut to the five's neighbourhood before it is decimated
    for the registration. Nefertiti subdivided to 140k vertices gets her points where her 35k mesh does."""
    import trimesh

    from rgbd_retarget.app.avatars.landmarks_fit import fit_landmarks
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on
    from rgbd_retarget.keyshapes.model import BlendshapeModel

    avatar = load_model(avatar_path("nefertiti"))
    hand = load_landmarks(Path(__file__).parent / "landmarks" / "nefertiti.json", avatar.faces, avatar.n_vertices)
    true = hand.positions(avatar.neutral, avatar.faces)
    span = np.linalg.norm(true[dlib(36)] - true[dlib(45)])
    small = fit_landmarks(avatar, ict, hand.only(FIVE)).landmarks.positions(avatar.neutral, avatar.faces)
    v, f = trimesh.remesh.subdivide(avatar.neutral, avatar.faces)
    assert len(v) > 100_000
    got = fit_landmarks(BlendshapeModel(v, f), ict, landmarks_on(v, f, true).only(FIVE)).landmarks.positions(v, f)
    apart = np.linalg.norm(got - small, axis=1) / span
    assert np.median(apart) < 0.01 and apart.max() < 0.05, (np.median(apart), apart.max())
    err = np.linalg.norm(got - true, axis=1) / span
    assert np.median(err) < 0.04, np.median(err)
