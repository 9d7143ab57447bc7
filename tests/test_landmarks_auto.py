"""Automatic landmarks against ICT's own (its authors placed them), the animal refusal, and the sample avatars."""

from pathlib import Path

import numpy as np
import pytest

from rgbd_retarget.app.data import avatar_path
from rgbd_retarget.app.avatars.landmarks_auto import find_landmarks
from rgbd_retarget.keyshapes import BlendshapeModel, InputError, load_landmarks
from rgbd_retarget.keyshapes.landmarks import dlib
from rgbd_retarget.keyshapes.files.mesh_io import load_mesh
from rgbd_retarget.keyshapes.method.pipeline import generate
from rgbd_retarget.keyshapes.method.quality import blink_ratio
from rgbd_retarget.render.context import headless_context

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def ctx():
    return headless_context()


def test_automatic_landmarks_land_on_icts_own(ctx, skin):
    turned = BlendshapeModel(skin.neutral @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]]).T, skin.faces)  # faces +x
    found = find_landmarks(ctx, turned)
    got = found.landmarks.positions(turned.neutral, turned.faces)
    true = skin.landmark_positions() @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]]).T
    iod = np.linalg.norm(true[dlib(36)] - true[dlib(45)])
    err = np.linalg.norm(got - true, axis=1) / iod
    # measured: median 3 %, mean 4 % of the inter-ocular distance
    assert np.median(err) < 0.06 and err.mean() < 0.08, (np.median(err), err.mean())
    assert found.confidence.shape == (51,) and 0 < found.confidence.mean() <= 1


def test_an_animal_gets_one_line_pointing_to_the_picker(ctx):
    with pytest.raises(InputError, match="landmarks pick"):
        find_landmarks(ctx, load_mesh(avatar_path("goathead")))


@pytest.mark.parametrize("name", ["demosthenes", "nefertiti"])
def test_sample_avatars_get_key_shapes(source, name):
    avatar = load_mesh(avatar_path(name))
    avatar.landmarks = load_landmarks(HERE / "landmarks" / f"{name}.json", avatar.faces, avatar.n_vertices)
    rig, report = generate(avatar, source)
    assert np.isfinite(rig.deltas).all() and rig.n_shapes == 57
    np.testing.assert_array_equal(rig.neutral, avatar.neutral)
    # statues' eyes are carved shut and their lips fused: the lids still come down well past halfway
    assert blink_ratio(rig, "eyeBlink_L", "L") < 0.5 and blink_ratio(rig, "eyeBlink_R", "R") < 0.7
    assert max(s["far_drift"] for s in report["shapes"].values()) < 0.01 * np.ptp(avatar.neutral, axis=0).max()
    # the fused lips stretch, they do not fold: measured 48 (demosthenes, of 33k faces, in the beard under the
    # chin) and 0 (nefertiti) flipped triangles in jawOpen; sampled across the lips without the jump fallback,
    # nefertiti had 33
    assert report["shapes"]["jawOpen"]["flipped_triangles"] <= {"demosthenes": 60, "nefertiti": 10}[name]


def test_picked_goat_gets_key_shapes_and_paper_beats_sumner(source):
    from rgbd_retarget.keyshapes.method.pipeline import Options
    from rgbd_retarget.keyshapes.method.quality import jaw_ratio

    goat = load_mesh(avatar_path("goathead"))
    goat.landmarks = load_landmarks(HERE / "landmarks" / "goathead.json", goat.faces, goat.n_vertices)
    paper, _ = generate(goat, source)
    sumner, _ = generate(goat, source, Options(method="sumner"))
    assert np.isfinite(paper.deltas).all()
    # eyes that face sideways shut (measured 0.15 / 0.12 of the lid gap left; 0.41 / 0.34 before the lids'
    # own gaps were carried and weighed), and each blink leaves the other eye open
    for side, other in (("L", "R"), ("R", "L")):
        assert blink_ratio(paper, f"eyeBlink_{side}", side) <= 0.2
        assert blink_ratio(paper, f"eyeBlink_{side}", other) > 0.9
        assert blink_ratio(paper, f"eyeBlink_{side}", side) < blink_ratio(sumner, f"eyeBlink_{side}", side) - 0.1
    assert jaw_ratio(paper) > 0.3


def test_landmarks_verb(tmp_path, capsys):
    from rgbd_retarget.app.cli import main

    assert main(["landmarks", "auto", str(avatar_path("nefertiti")), "-o", str(tmp_path / "l.json"),
                 "--preview", str(tmp_path / "p.png")]) == 0
    import cv2

    shown = cv2.imread(str(tmp_path / "p.png"))  # the 51 written, front and side, as `landmarks fit` shows them
    assert shown.shape == (480, 960, 3)
    green = (shown[..., 1] > 200) & (shown[..., 0] < 120) & (shown[..., 2] < 120)  # the five the rest came from
    assert green.sum() > 20
    avatar = load_mesh(avatar_path("nefertiti"))
    assert len(load_landmarks(tmp_path / "l.json", avatar.faces, avatar.n_vertices).face) == 51
    assert main(["landmarks", "auto", str(avatar_path("goathead")), "-o", str(tmp_path / "g.json")]) == 2
    assert "landmarks pick" in capsys.readouterr().err and not (tmp_path / "g.json").exists()


def test_lid_points_stay_on_the_lids_of_empty_sockets(ctx, ict):
    """Another face than ICT's generic one, with eye sockets but no eyeballs: the rays of the lid points pass
    through the slit; they belong on the lid margin, not on the socket a centimetre behind."""
    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.app.avatars.landmarks_auto import contour_warnings
    from rgbd_retarget.keyshapes.source.ict import with_identity

    person = with_identity(ict, ict_dir(), 1)
    keep = [person.part_names.index(p) for p in ("face", "head_and_neck", "eye_socket_left", "eye_socket_right")]
    head, _ = person.restricted(np.flatnonzero(np.isin(person.vertex_part[person.faces], keep).all(axis=1)))
    found = find_landmarks(ctx, BlendshapeModel(head.neutral, head.faces))
    got = found.landmarks.positions(head.neutral, head.faces)
    true = person.landmark_positions()
    lids = [dlib(i) for i in (37, 38, 40, 41, 43, 44, 46, 47)]
    err = np.linalg.norm(got[lids] - true[lids], axis=1) / np.linalg.norm(true[dlib(36)] - true[dlib(39)])
    # measured: 0.02-0.12 eye widths (cast through the slit, before: 0.86-1.14)
    assert err.max() < 0.25, err.round(2)
    assert found.warnings == []
    # a lid point pushed back into the socket is reported, by name
    moved = true.copy()
    moved[dlib(38)] += 0.5 * np.linalg.norm(true[dlib(36)] - true[dlib(39)]) * np.array([0, 0, -1.0])
    lines = contour_warnings(moved)
    assert any("dlib 38)" in line for line in lines)
    assert all(any(f"dlib {i})" in line for i in (37, 38, 39)) for line in lines)  # it and its neighbours only
