"""Avatars laid out as artists export them, the way a user takes them: `retarget landmarks auto`, then
`retarget keyshapes --names arkit`, then the Khronos validator and three.js / three-vrm in chromium. A VRoid-like
VRM 1.0 (eight face primitives over a seamed skin, eyes in three layers, teeth, tongue, hair) and a low-poly game
character (an OBJ cut into UV charts, with eyeballs, brows, a moustache and a hat under generic names)."""

import json

import numpy as np
import pytest

from rgbd_retarget.app.cli import main
from rgbd_retarget.keyshapes.landmarks import NAMES, Landmarks, dlib, load_landmarks, save_landmarks
from rgbd_retarget.keyshapes.files.model_io import load_model
from rgbd_retarget.keyshapes.method.parts import face_parts, welded, welded_model

from avatar_files import build, game_character, validate, vroid_parts
from test_viewer import open_viewer, picture

EYE_KINDS = ("eye_left", "eye_right")


@pytest.fixture(scope="module")
def vroid(ict, tmp_path_factory):
    """The VRoid-like head through the CLI: (avatar, truth landmark file, automatic landmark file, rig, report)."""
    folder = tmp_path_factory.mktemp("vroid")
    avatar, truth = build(ict, folder, "vrm1", vroid_parts(ict), "vroid")
    auto, rig, report = folder / "auto.json", folder / "rig.vrm", folder / "report.json"
    assert main(["landmarks", "auto", str(avatar), "-o", str(auto)]) == 0
    assert main(["keyshapes", str(avatar), "--landmarks", str(auto), "-o", str(rig), "--names", "arkit",
                 "--report", str(report)]) == 0
    return avatar, truth, auto, rig, json.loads(report.read_text())


@pytest.fixture(scope="module")
def character(ict, tmp_path_factory):
    """The game character through the CLI: (avatar, automatic landmark file, the landmark file published with
    it, rig, report)."""
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on

    folder = tmp_path_factory.mktemp("character")
    avatar, points = game_character(ict, folder)
    model = load_model(avatar)
    skin = np.flatnonzero(model.vertex_part[model.faces[:, 0]] == model.part_names.index("skin"))
    given = landmarks_on(model.neutral, model.faces[skin], points)
    given.face = skin[given.face]
    save_landmarks(folder / "given.json", given)
    auto, rig, report = folder / "auto.json", folder / "rig.glb", folder / "report.json"
    assert main(["landmarks", "auto", str(avatar), "-o", str(auto)]) == 0
    assert main(["keyshapes", str(avatar), "--landmarks", str(auto), "-o", str(rig), "--names", "arkit",
                 "--report", str(report)]) == 0
    return avatar, auto, folder / "given.json", rig, json.loads(report.read_text())


def _kinds(report, word):
    return {k for name, kinds in report["parts"].items() if word in name for k in kinds}


def _landmark_parts(avatar, marks_file):
    model = load_model(avatar)
    marks = load_landmarks(marks_file, model.faces, model.n_vertices)
    return model, marks, [model.part_names[model.vertex_part[model.faces[f, 0]]] for f in marks.face]


def test_a_vroid_like_head_goes_from_automatic_landmarks_to_a_vrm_with_arkit_shapes(vroid):
    avatar, truth, auto, rig, report = vroid
    model, marks, parts = _landmark_parts(avatar, auto)
    # never on an eyeball, an iris, a highlight, a tooth or the tongue: on the skin and what rides on it
    assert all(("SKIN" in p or "Brow" in p or "Eyelash" in p or "Eyeline" in p) for p in parts), parts
    median, most = _error(model, marks, load_landmarks(truth, model.faces, model.n_vertices))
    # the detector's five cast, the rest placed from them: 0.009 / 0.042 (every point cast: 0.035 / 0.103)
    assert median < 0.02 and most < 0.08, (median, most)
    # each part's kind, from its name and its place
    assert _kinds(report, "EyeWhite") == _kinds(report, "EyeIris") == _kinds(report, "EyeHighlight") == \
        set(EYE_KINDS)
    assert _kinds(report, "FaceMouth") == _kinds(report, "Tongue") == {"jaw", "still"}
    for word in ("FaceBrow", "FaceEyelash", "FaceEyeline", "Hair"):
        assert _kinds(report, word) == {"follow"}, word
    shapes = report["shapes"]
    assert shapes["eyeBlink_L"]["eyelid_gap_ratio"] <= 0.2 and shapes["eyeBlink_R"]["eyelid_gap_ratio"] <= 0.2
    assert 0.75 <= shapes["jawOpen"]["jaw_open_ratio"] / shapes["jawOpen"]["source_jaw_open_ratio"] <= 1.33
    assert validate(rig)[0]["errors"] == 0
    # the skin's seam: both copies of a vertex move as one in every shape
    out = load_model(rig)
    _, _, weld = welded(out.neutral, out.faces, out.vertex_part)
    copies = np.flatnonzero(np.bincount(weld)[weld] > 1)
    assert len(copies) > 50
    first = np.unique(weld[copies], return_index=True)[1]
    moved = out.deltas[:, copies] - out.deltas[:, copies[first]][:, np.searchsorted(weld[copies[first]],
                                                                                     weld[copies])]
    assert np.abs(moved).max() < 1e-6


def test_what_rides_on_the_skin_stays_on_it_and_the_eyes_turn_as_one(vroid):
    """Brows, lashes and eyelines keep their distance to the skin under them as it moves (nothing tears); the
    eye white, iris and highlight of an eye turn by one rigid motion in its look shapes and not in a blink."""
    from rgbd_retarget.keyshapes.method.closest import Surface, barycentric

    rig = load_model(vroid[3])
    part = {name: np.flatnonzero(rig.vertex_part == k) for k, name in enumerate(rig.part_names)}
    named = lambda word: np.concatenate([v for n, v in part.items() if word in n])  # noqa: E731
    skin_faces = rig.faces[np.isin(rig.faces, named("SKIN")).all(axis=1)]
    riders = np.concatenate([named("FaceBrow"), named("FaceEyelash"), named("FaceEyeline")])
    # measured to the skin point each lies over in the neutral, not to the closest skin in the shape: a shut eye
    # brings the other lid's skin to within 0.1 mm of the lashes over the upper one (1.1 mm nearer than before)
    under, face = Surface(rig.neutral, skin_faces).closest(rig.neutral[riders])
    bary = barycentric(under, rig.neutral[skin_faces[face]])
    before = np.linalg.norm(under - rig.neutral[riders], axis=1)
    for name in ("eyeBlinkLeft", "browInnerUp", "browOuterUpRight", "eyeWideLeft"):
        shape = rig.shape(name)
        after = np.linalg.norm(np.einsum("ij,ijk->ik", bary, shape[skin_faces[face]]) - shape[riders], axis=1)
        assert np.median(np.abs(after - before)) < 5e-5 and np.abs(after - before).max() < 1e-3, name
    left_eye = np.concatenate([named(w) for w in ("EyeWhite", "EyeIris", "EyeHighlight")])
    left_eye = left_eye[rig.neutral[left_eye, 0] > 0]  # the subject's left is +x
    rest = rig.neutral[left_eye]
    moved = rig.shape("eyeLookUpLeft")[left_eye]
    a, b = rest - rest.mean(axis=0), moved - moved.mean(axis=0)
    u, _, vt = np.linalg.svd(b.T @ a)
    assert np.abs(a @ (u @ vt).T - b).max() < 1e-6  # one rigid turn for white, iris and highlight
    assert np.abs(moved - rest).max() > 1e-3  # and a turn it is
    assert np.abs(rig.deltas[rig.index("eyeBlinkLeft"), left_eye]).max() == 0


def test_the_parts_kinds_come_from_geometry_when_the_names_say_nothing(vroid):
    avatar, _, auto, _, report = vroid
    model = load_model(avatar)
    vertices, faces, weld, part = welded_model(model)
    marks = load_landmarks(auto, model.faces, model.n_vertices)
    generic = [f"Material.{i:03d}" for i in range(len(model.part_names))]
    kind = face_parts(vertices, faces, marks, generic, part).kind[weld]
    for k, name in enumerate(model.part_names):
        if "Hair" in name or "Body" in name:
            continue  # unnamed, hair that floats a centimetre off the skin is as still as a body
        assert set(kind[model.vertex_part == k]) == set(report["parts"][name]), name


def test_a_landmark_on_an_eyeball_or_a_tooth_is_one_line(vroid, tmp_path, capsys):
    avatar, truth, _, _, _ = vroid
    model = load_model(avatar)
    marks = load_landmarks(truth, model.faces, model.n_vertices)
    for part, point in (("EyeWhite", dlib(37)), ("FaceMouth", dlib(66))):
        k = next(i for i, n in enumerate(model.part_names) if part in n)
        faces = np.flatnonzero(model.vertex_part[model.faces[:, 0]] == k)
        target = marks.positions(model.neutral, model.faces)[point]
        face = faces[np.argmin(np.linalg.norm(model.neutral[model.faces[faces]].mean(axis=1) - target, axis=1))]
        moved = Landmarks(marks.face.copy(), marks.bary.copy(), marks.vertex.copy())
        moved.face[point], moved.bary[point], moved.vertex[point] = face, [1 / 3] * 3, -1
        save_landmarks(tmp_path / "bad.json", moved)
        out = tmp_path / "out.vrm"
        assert main(["keyshapes", str(avatar), "--landmarks", str(tmp_path / "bad.json"), "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and NAMES[point] in err and part in err, err
        assert ("eyeball" if part == "EyeWhite" else "teeth") in err and not out.exists()


def _error(model, found, truth):
    """Median and largest distance `(2,)` of the landmarks `found` from `truth`, in eye spans (corner to corner)."""
    a, t = found.positions(model.neutral, model.faces), truth.positions(model.neutral, model.faces)
    d = np.linalg.norm(a - t, axis=1) / np.linalg.norm(t[dlib(36)] - t[dlib(45)])
    return np.median(d), d.max()


def test_a_low_poly_game_character_in_uv_charts(character):
    avatar, auto, given, rig, report = character
    model, marks, parts = _landmark_parts(avatar, auto)
    assert "eyes" not in parts  # the eyeballs, seen through the lids, carry none
    # placed from the detector's five: 0.027 / 0.101 (every point cast, the lids on their slits' margins:
    # 0.043 / 0.130; without the margins the lower lids lay mid-eye, up to 0.25 off)
    median, most = _error(model, marks, load_landmarks(given, model.faces, model.n_vertices))
    assert median < 0.035 and most < 0.13, (median, most)
    assert report["parts"]["eyes"].keys() == set(EYE_KINDS)  # low-poly spheres, by geometry alone
    assert report["parts"]["gear"].keys() == {"follow", "still"}  # brows and moustache; the hat stands off
    shapes = report["shapes"]
    assert shapes["eyeBlink_L"]["eyelid_gap_ratio"] <= 0.2 and shapes["eyeBlink_R"]["eyelid_gap_ratio"] <= 0.2
    assert 0.6 <= shapes["jawOpen"]["jaw_open_ratio"] / shapes["jawOpen"]["source_jaw_open_ratio"] <= 1.33
    assert validate(rig)[0]["errors"] == 0
    assert model.n_vertices > 1.2 * len(welded(model.neutral, model.faces)[0])  # the charts' copies


def _moves(page, name):
    """Set key shape `name` to 1: the mean row of the pixels that change (a fraction of the height), and the
    picture after."""
    before = picture(page)
    page.evaluate(f"window.viewer.setWeight({json.dumps(name)}, 1)")
    after = picture(page)
    page.evaluate(f"window.viewer.setWeight({json.dumps(name)}, 0)")
    moved = np.abs(before - after).sum(axis=2) > 30
    assert moved.sum() > 150, (name, moved.sum())
    return np.nonzero(moved)[0].mean() / moved.shape[0], after


@pytest.mark.parametrize("which", ["vroid", "character"])
def test_the_blink_shuts_and_the_jaw_opens_in_the_browser(browser, vroid, character, which, tmp_path):
    import cv2

    rig = (vroid if which == "vroid" else character)[3]
    page, server, _, outside = open_viewer(browser, rig)
    try:
        names = page.evaluate("window.viewer.names")
        assert {"eyeBlinkLeft", "eyeBlinkRight", "jawOpen"} <= set(names)
        (left, shut), (right, _), (jaw, open_) = (_moves(page, n) for n in ("eyeBlinkLeft", "eyeBlinkRight",
                                                                             "jawOpen"))
        cv2.imwrite(str(tmp_path / f"{which}.png"), np.hstack([shut, open_]).astype(np.uint8))
        assert abs(left - right) < 0.05 and max(left, right) + 0.05 < jaw  # the eyes, above the mouth
        assert not outside
    finally:
        page.close()
        server.shutdown()


@pytest.mark.parametrize("kind", ["glb", "vrm1", "vrm0"])
def test_the_skinned_test_avatars_go_from_automatic_landmarks_too(files, kind, tmp_path):
    """The skinned head with a body (GLB, VRM 1.0, VRM 0.x facing -z): its face framed by the head bone, the
    points on the skin (none on the eyeballs or teeth), close to the landmarks it was made with, and a rig whose
    eyes shut and jaw opens."""
    avatar, given = files[kind]
    auto, report = tmp_path / "auto.json", tmp_path / "report.json"
    assert main(["landmarks", "auto", str(avatar), "-o", str(auto)]) == 0
    model, marks, parts = _landmark_parts(avatar, auto)
    assert set(parts) == {"Skin"}, parts
    median, most = _error(model, marks, load_landmarks(given, model.faces, model.n_vertices))
    assert median < 0.05 and most < 0.15, (median, most)
    assert main(["keyshapes", str(avatar), "--landmarks", str(auto), "-o", str(tmp_path / f"rig{avatar.suffix}"),
                 "--report", str(report)]) == 0
    shapes = json.loads(report.read_text())["shapes"]
    assert shapes["eyeBlink_L"]["eyelid_gap_ratio"] <= 0.2 and shapes["eyeBlink_R"]["eyelid_gap_ratio"] <= 0.2
    assert 0.75 <= shapes["jawOpen"]["jaw_open_ratio"] / shapes["jawOpen"]["source_jaw_open_ratio"] <= 1.33
