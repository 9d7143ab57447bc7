"""Tracking from colour alone (a webcam): the performer filmed as a webcam does, scored against its truth."""

import numpy as np
import pytest

from rgbd_retarget.tracking.calibration import CalibrationOptions, pupil_distance
from rgbd_retarget.tracking.evaluation import evaluate
from rgbd_retarget.tracking.fitter import FitWeights
from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook
from rgbd_retarget.tracking.tracker import Tracker

FACE = np.arange(0, 9409)  # ICT "full face area"


def score(model, performer, frames, skip=10, **kwargs) -> dict:
    kwargs.setdefault("calibration", None)
    tracker = Tracker(model, face_region=FACE, **kwargs)
    with np.errstate(invalid="ignore", divide="ignore"):  # a weight that never moves has no correlation (NaN)
        r = evaluate(tracker, performer, frames, FACE, skip=skip)
    r["tracker"] = tracker
    assert not r["lost"], r["lost"]
    return r


@pytest.fixture(scope="module")
def blinking(ict):
    """Performance 5 filmed as a webcam does, to frame 121: it blinks at frames 115-119."""
    return list(Synthetic(ict, frames=122, seed=5, webcam=WebcamLook()))


@pytest.fixture(scope="module")
def facing(ict):
    """Performance 13 filmed as a webcam does, 100 frames: its calibration second faces the camera, the eyes ahead."""
    return list(Synthetic(ict, frames=100, seed=13, webcam=WebcamLook()))


def test_colour_only_blinks_when_the_eyes_points_are_weighed_as_they_err(ict, blinking):
    """The predictor shifts an eye's points together more than it moves them apart: weighed as one shared shift
    and small departures, the lid gap's half-closing at a blink outweighs the priors; weighed as independent
    2 px errors it did not (this performance: r 0.30 / 0.35). Both without the image's word on shut eyes
    (`shut_px`), which would lift both."""
    frames = blinking[:120]
    assert not any(frame.has_depth for frame, _ in frames)
    shared = score(ict, ict, frames, fit_weights=FitWeights(shut_px=None))["corr"]
    independent = score(ict, ict, frames, fit_weights=FitWeights(eye_px=None, shut_px=None))["corr"]
    for eye in ("eyeBlink_L", "eyeBlink_R"):
        assert shared[eye] >= 0.8, shared
        assert shared[eye] >= np.nan_to_num(independent[eye]) + 0.3, (shared, independent)


def test_a_shut_eye_is_read_from_the_image_where_the_predictors_lids_stay_apart(ict, blinking):
    """Performance 5 blinks at frames 115-119. On the webcam-like frames dlib's lid points stay apart on the shut
    eyes; their openings show no white (`pupils.shut`), and the fit takes that word: the blink is followed
    (without it the fit's eyeBlink stayed under 0.35 in those frames)."""
    import cv2

    from rgbd_retarget.tracking.detector import Dlib68
    from rgbd_retarget.tracking.pupils import shut

    frames = blinking
    detector = Dlib68()
    readings = {}
    for frame, truth in frames[105:]:
        gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY)
        box, _ = detector.find(gray)
        blink = min(truth["weights"]["eyeBlink_L"], truth["weights"]["eyeBlink_R"])
        readings[frame.index] = (blink, shut(gray, detector.landmarks(gray, box)))
    assert max(r.max() for b, r in readings.values() if b < 0.1) < 0.2, readings
    assert np.mean([r.min() >= 0.8 for b, r in readings.values() if b > 0.7]) >= 0.6, readings

    def blinks(weights):
        tracker = Tracker(ict, face_region=FACE, calibration=None, fit_weights=weights)
        fitted = {f.index: tracker.track(f)["weights"] for f, _ in frames}
        return {i: min(fitted[i]["eyeBlink_L"], fitted[i]["eyeBlink_R"]) for i, (b, _) in readings.items() if b > 0.7}

    taken, without = blinks(FitWeights()), blinks(FitWeights(shut_px=None))
    assert max(without.values()) < 0.4, without
    assert np.median(list(taken.values())) >= 0.6, (taken, without)


def test_the_users_ipd_sets_the_heads_distance_from_colour_alone(ict):
    """A performer whose face is 4 % smaller than the template reads 4 % farther from colour alone; scaled to
    the performer's interpupillary distance, the head sits where the truth has it."""
    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.source.ict import with_identity

    performer = with_identity(ict, ict_dir(), 0)
    frames = list(Synthetic(performer, frames=45, seed=5, webcam=WebcamLook()))
    prior = score(ict, performer, frames)
    told = score(ict, performer, frames, ipd_m=pupil_distance(performer))
    assert told["trans"] <= 0.6 * prior["trans"], (told["trans"], prior["trans"])
    assert told["rms"] <= 0.6 * prior["rms"]
    assert told["mae"] == pytest.approx(prior["mae"], abs=0.005)  # the weights do not depend on the scale


def test_colour_only_calibration_learns_the_mouths_habit_alone(ict, facing, monkeypatch):
    """No depth to bend the neutral by: the calibration second learns where the detector puts the mouth's points
    on this face (a closed mouth it reads a little open), and nothing of the eyes and brows, whose offsets would
    learn that second's pose error."""
    from rgbd_retarget.tracking.evaluation import true_landmarks
    from rgbd_retarget.tracking.fitter import Fitter

    frames = facing
    plain = score(ict, ict, frames, skip=31)
    built, build = [], Fitter.__init__
    monkeypatch.setattr(Fitter, "__init__", lambda self, *a, **k: (built.append(a[0]), build(self, *a, **k))[1])
    calibrated = score(ict, ict, frames, skip=31, calibration=CalibrationOptions())
    tracker = calibrated["tracker"]
    model, offsets, pupils = tracker.calibrated
    assert model is tracker.template  # the neutral stays the template's
    assert not offsets[:31].any() and np.abs(offsets[31:]).max() > 5e-4
    assert calibrated["mae"] <= plain["mae"] - 0.002, (calibrated["mae"], plain["mae"])
    # the template's fitter kept, its offsets changed (`with_offsets`), not built again: it fits as one built so
    assert len(built) == 1
    frame, truth = frames[50]
    uv = true_landmarks(ict, frame, truth)
    again = object.__new__(Fitter)
    build(again, ict, face_region=FACE, landmark_offsets=offsets, pupil_offsets=pupils)  # the constructor unpatched
    a, b = (f.fit(uv, None, frame.intrinsics, truth["pose"]["R"], truth["pose"]["t"]) for f in (tracker.fitter, again))
    np.testing.assert_allclose(a.weights, b.weights, atol=1e-12)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)


def test_the_calibration_learns_where_the_finder_puts_a_pupil_looking_ahead(ict, facing):
    """Performance 13 faces the camera in its calibration second, the eyes ahead: where the disc finder put the
    pupils then (against the eye corners, as the fitter reads them) is taken for looking ahead, and the gaze
    after it is read against that. Without it the finder's habit (a pupil a millimetre or two low) reads as a
    look down held all session."""
    frames = facing
    learnt = score(ict, ict, frames, skip=31, calibration=CalibrationOptions(), pupils="disc")
    model, mouth, pupils = learnt["tracker"].calibrated
    assert pupils.shape == (2, 3) and 5e-4 < np.abs(pupils).max() < 4e-3, pupils
    tracker = Tracker(ict, face_region=FACE, pupils="disc")
    tracker.resume((model, mouth, None))  # the same calibration, the pupils read against the model's
    with np.errstate(invalid="ignore", divide="ignore"):
        plain = evaluate(tracker, ict, frames, FACE, skip=31)
    assert np.median(learnt["gaze_deg"]) <= np.median(plain["gaze_deg"]) - 1.5, (
        np.median(learnt["gaze_deg"]), np.median(plain["gaze_deg"]))


def test_pupil_offsets_come_from_the_frames_that_face_the_camera_with_the_pupils_whole(ict):
    """Views made by hand: the detector's landmarks where the model has them, the pupils 1 mm right and 2 mm
    low of the model's in the two frames that face the camera and show them whole; in four more, turned 30° or
    with the pupils half hidden, a centimetre off. Those four are not taken (were they, the median would be
    theirs)."""
    from rgbd_retarget.keyshapes.source.eyes import Eyes
    from rgbd_retarget.render.camera import MODEL_TO_CAMERA
    from rgbd_retarget.tracking.calibration import NeutralObservations, pupil_offsets
    from rgbd_retarget.tracking.capture.frames import Intrinsics
    from scipy.spatial.transform import Rotation

    k = Intrinsics.from_fov(640, 480, 57.0)
    eyes, marks = Eyes.of(ict), ict.landmark_positions()
    shift = np.array([0.001, -0.002, 0.0])
    observations = NeutralObservations(ict, FACE)
    assert pupil_offsets(ict, observations, corners=1.0) is None  # nothing seen
    for yaw, wrong, shown in ((0, 0.0, 1.0), (5, 0.0, 1.0), (30, 0.01, 1.0), (-30, 0.01, 1.0), (0, 0.01, 0.2),
                              (-5, 0.01, 0.5)):
        r = MODEL_TO_CAMERA @ Rotation.from_euler("y", yaw, degrees=True).as_matrix()
        t = np.array([0.0, 0.0, 0.5]) - r @ marks.mean(axis=0)
        uv = k.project(marks @ r.T + t)
        pupils = k.project((eyes.pupils + shift + wrong) @ r.T + t)
        observations.views.append((uv, r, t, k, (pupils, np.full(2, shown))))
    got = pupil_offsets(ict, observations, corners=1.0)
    np.testing.assert_allclose(got[:, :2], np.tile(shift[:2], (2, 1)), atol=2e-4)


def test_the_two_sides_of_a_face_are_pulled_together_unless_they_clearly_differ(ict):
    """Colour only, true landmarks of the template held for 15 frames: a wink and a one-sided smile are read
    much as without the pull between the sides; a symmetric smile under 1.5 px of landmark noise reads its two
    sides closer together with it."""
    from rgbd_retarget.tracking.fitter import Fitter

    source = Synthetic(ict, frames=1, seed=5)
    k, (r, t) = source.intrinsics, source.pose(0)
    rng = np.random.default_rng(0)

    def held(expression, weights, noise=0.0):
        uv = k.project(ict.landmark_positions(ict.evaluate(ict.weight_vector(expression))) @ r.T + t)
        fitter = Fitter(ict, weights, face_region=FACE, gaze=False)
        fit, read = None, []
        for _ in range(15):
            fit = fitter.fit(uv + rng.normal(0, noise, uv.shape), None, k, *((fit.rotation, fit.translation,
                             fit.weights) if fit else (None, None, None)))
            read.append(fit.weights)
        return np.array(read)

    on, off = FitWeights(), FitWeights(symmetry=0.0)
    smile_l, smile_r = ict.index("mouthSmile_L"), ict.index("mouthSmile_R")
    wink = held({"eyeBlink_L": 1.0}, on)[-1]
    assert wink[ict.index("eyeBlink_L")] >= 0.9 and wink[ict.index("eyeBlink_R")] <= 0.05, wink
    smirk, plain = held({"mouthSmile_L": 0.7}, on)[-1], held({"mouthSmile_L": 0.7}, off)[-1]
    assert smirk[smile_l] >= plain[smile_l] - 0.1 and smirk[smile_r] <= 0.05, (smirk, plain)
    both = {"mouthSmile_L": 0.5, "mouthSmile_R": 0.5}
    apart = [np.abs(np.diff(held(both, w, noise=1.5)[:, [smile_l, smile_r]], axis=1)).mean() for w in (on, off)]
    assert apart[0] <= 0.7 * apart[1], apart


def test_an_ipd_that_is_no_persons_is_refused_in_one_line(tmp_path, capsys):
    from rgbd_retarget.app.cli import main

    assert main(["synth", "-o", str(tmp_path / "s"), "--frames", "2", "--webcam"]) == 0
    capsys.readouterr()
    assert main(["track", str(tmp_path / "s"), "-o", str(tmp_path / "t.jsonl"), "--ipd", "6.3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ipd 6.3" in err[0] and "40-80 mm" in err[0]
    assert not (tmp_path / "t.jsonl").exists()
