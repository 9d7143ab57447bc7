"""Eyes and gaze: the eyeballs' turns, the pupils in rendered frames, and the tracker's gaze against the truth."""

import numpy as np
import pytest

from rgbd_retarget.keyshapes.method.parts import face_frame
from rgbd_retarget.keyshapes.source.eyes import Eyes, PUPIL_DEGREES, angles, eyeballs, look_weights, turning_eyes
from rgbd_retarget.tracking.calibration import CalibrationOptions
from rgbd_retarget.tracking.evaluation import evaluate, true_landmarks
from rgbd_retarget.tracking.pupils import CROP, DarkestDisc, crop_frames, to_image
from rgbd_retarget.tracking.capture.synthetic import Synthetic
from rgbd_retarget.tracking.tracker import Tracker

FACE = np.arange(0, 9409)


@pytest.fixture(scope="module")
def looking(ict):
    """A person looking about for three seconds (after the lead-in second), blinking at frames 82-83."""
    return list(Synthetic(ict, frames=90, seed=7))


def test_look_weights_turn_the_eyes_by_the_angles_asked(ict):
    eyes = Eyes.of(ict)
    frame = face_frame(ict.landmark_positions())
    straight = angles(eyes.directions(np.zeros(ict.n_shapes)), frame)
    for yaw, pitch in ((15, 0), (-20, 0), (0, 10), (0, -20), (12, -8)):
        w = look_weights(ict.names, np.array([yaw]), np.array([pitch]))[0]
        got = angles(eyes.directions(w), frame) - straight
        # weights blend the turns' vertex motions linearly, which shortens a turn a little (the chord)
        np.testing.assert_allclose(got, [[yaw, pitch]] * 2, atol=1.6)


def test_the_rendered_eyeballs_turn_as_the_pupil_model_says(ict):
    turned = turning_eyes(ict)
    eyes = Eyes.of(ict)
    frame = face_frame(ict.landmark_positions())
    w = look_weights(ict.names, np.array([18.0]), np.array([-9.0]))[0]
    moved = turned.evaluate(w)
    for k, idx in enumerate(eyeballs(ict).values()):
        ball = ict.neutral[idx]
        toward = (ball - eyes.centres[k]) / np.linalg.norm(ball - eyes.centres[k], axis=1, keepdims=True)
        cap = toward @ frame[2] > np.cos(np.radians(PUPIL_DEGREES))
        np.testing.assert_allclose(moved[idx][cap].mean(axis=0), eyes.pupil_points(w)[k], atol=1e-12)
    skin = np.flatnonzero(ict.surface)
    np.testing.assert_array_equal(moved[skin], ict.evaluate(w)[skin])  # the lids move as ICT's shapes say


def test_crops_map_back_to_the_image():
    rng = np.random.default_rng(0)
    points = rng.uniform(100, 300, (68, 2))
    points[[36, 39, 42, 45]] = [[150, 200], [180, 202], [210, 201], [240, 198]]
    for frame in crop_frames(points):
        xy = rng.uniform(0, CROP, 2)
        np.testing.assert_allclose(frame[:, :2] @ to_image(frame, xy) + frame[:, 2], xy, atol=1e-9)
    left, right = crop_frames(points)
    # both eyes' outer corners land on the crop's left (the left eye is mirrored)
    assert (left[:, :2] @ points[45] + left[:, 2])[0] < CROP / 2
    assert (right[:, :2] @ points[36] + right[:, 2])[0] < CROP / 2


def test_pupils_are_found_where_the_truth_has_them(ict, looking):
    eyes, finder = Eyes.of(ict), DarkestDisc()
    errors, shut_shown, open_shown = [], [], []
    for frame, truth in looking:
        w = ict.weight_vector(truth["weights"])
        r, t = np.array(truth["pose"]["R"]), np.array(truth["pose"]["t"])
        points = np.vstack([np.zeros((17, 2)), true_landmarks(ict, frame, truth)])
        pupils, shown = finder.find(frame.color, points)
        true = frame.intrinsics.project(eyes.pupil_points(w) @ r.T + t)
        width = np.linalg.norm(points[45] - points[42])
        blink = min(truth["weights"]["eyeBlink_L"], truth["weights"]["eyeBlink_R"])
        if blink > 0.7:
            shut_shown.append(shown.max())
        elif blink < 0.1:
            errors.append(np.linalg.norm(pupils - true, axis=1) / width)
            open_shown.append(shown.min())
    # on these frames: median 0.03 eye widths (under a pixel); a shut eye shows no pupil
    assert np.median(errors) < 0.08, np.median(errors)
    assert shut_shown and max(shut_shown) < 0.3 and np.median(open_shown) > 0.8, (shut_shown, np.median(open_shown))


def test_a_lid_shut_over_the_pupil_hides_it(ict):
    # performance 5 blinks at frames 115-119: the shut eye's lashes are dark and inside its thin contour, and the
    # iris's contrast alone showed them as a whole pupil low in the eye (a blink read as a look down)
    finder, shut, opened = DarkestDisc(), [], []
    for frame, truth in list(Synthetic(ict, frames=122, seed=5))[105:]:
        points = np.vstack([np.zeros((17, 2)), true_landmarks(ict, frame, truth)])
        _, shown = finder.find(frame.color, points)
        blink = min(truth["weights"]["eyeBlink_L"], truth["weights"]["eyeBlink_R"])
        (shut if blink > 0.7 else opened if blink < 0.1 else []).append(shown)
    assert len(shut) >= 2 and np.max(shut) < 0.3, shut
    assert np.min(opened) > 0.8, opened


def test_the_tracker_follows_the_gaze(ict):
    frames = list(Synthetic(ict, frames=90, seed=12))  # looks 16° away most of the time
    errors = {}
    for pupils in ("disc", None):
        tracker = Tracker(ict, face_region=FACE, calibration=CalibrationOptions(), pupils=pupils)
        r = evaluate(tracker, ict, frames, FACE, skip=31, correlate=())  # no blink in these frames to correlate
        assert not r["lost"]
        errors[pupils] = r["gaze_deg"]
    # followed: 2.7° median, 6.7° p95 over these 59 frames; with the eyes held ahead: 15.8°, 21.4°. (On other short
    # performances it does less well, once worse than holding ahead: the benchmark scores eight long ones.)
    g = errors["disc"]
    assert np.median(g) < 5.0 and np.percentile(g, 95) < 12.0, (np.median(g), np.percentile(g, 95))
    assert np.median(g) < 0.5 * np.median(errors[None])


def test_without_a_pupil_finder_the_eyes_look_ahead(ict, looking):
    seeing = Tracker(ict, face_region=FACE)
    assert all(len(seeing.track(frame)["pupils2d"]) == 2 for frame, _ in looking[30:33])
    tracker = Tracker(ict, face_region=FACE, pupils=None)
    records = [tracker.track(frame) for frame, _ in looking[30:40]]
    ahead = Eyes.of(ict).directions(np.zeros(ict.n_shapes))
    for rec in records:
        assert all(rec["weights"][n] == 0.0 for n in rec["weights"] if n.startswith("eyeLook"))
        np.testing.assert_allclose([rec["gaze"]["left"], rec["gaze"]["right"]], ahead, atol=1e-5)
        assert "pupils2d" not in rec


def test_a_hidden_pupil_holds_the_gaze_it_is_given(ict):
    """Where a pupil does not show (a blink), its eye's gaze holds: to the last frame's by default, or to the
    gaze handed over as `held` (the tracker's: when the pupil last showed whole, before the lid came down)."""
    from rgbd_retarget.render.camera import Intrinsics, look_at_model
    from rgbd_retarget.tracking.fitter import Fitter

    fitter = Fitter(ict, face_region=FACE)
    k = Intrinsics.from_fov(640, 480, 40.0)
    r, t = look_at_model(ict.neutral[FACE], k)
    w = np.zeros(ict.n_shapes)
    uv = k.project(ict.landmark_positions(ict.evaluate(w)) @ r.T + t)
    pupils = (k.project(fitter.eyes.pupil_points(w) @ r.T + t), np.array([0.0, 1.0]))  # the left eye's hidden
    down_l, down_r = ict.index("eyeLookDown_L"), ict.index("eyeLookDown_R")
    previous = w.copy()
    previous[[down_l, down_r]] = 0.6  # as read while the lids came down over the pupils' tops
    held = fitter.fit(uv, None, k, r, t, previous, pupils=pupils).weights
    anchored = fitter.fit(uv, None, k, r, t, previous, pupils=pupils, held=w).weights
    assert held[down_l] > 0.5 and anchored[down_l] < 0.1, (held[down_l], anchored[down_l])
    assert anchored[down_r] < 0.1  # the right pupil shows ahead: read, not held (the eyes' tie pulls it less)
