"""MediaPipe's Face Landmarker as the landmark source: the correspondence onto the model's 51 landmarks, the
scores against a person's rest, and the tracker on the synthetic performer filmed as a webcam does."""

import json

import numpy as np
import pytest

from rgbd_retarget.tracking.face_mesh import CORRESPONDENCE, ScoreLevels, arkit_columns, correspondence, model_scores
from rgbd_retarget.tracking.face_mesh_correspondence import IRIS_FIRST, fit


def test_the_correspondence_fit_finds_a_convex_combination_it_was_made_from():
    """Landmarks made as known convex combinations of moving points (and noise) come back as those points and
    weights; a point the irises would explain better is still made of the others."""
    rng = np.random.default_rng(0)
    n, across = 200, 22  # a 22-wide grid of points 20 px apart, moved as a face moves: the whole, and each a little
    base = 20.0 * np.stack(np.divmod(np.arange(478), across)[::-1], axis=1)
    meshes = base[None] * rng.uniform(0.8, 1.2, (n, 1, 1)) + rng.normal(0, 50, (n, 1, 2))
    meshes = meshes + rng.normal(0, 3, meshes.shape)
    made = [([100, 101, 100 + across], [0.5, 0.3, 0.2]), ([300, 301], [0.7, 0.3])]
    truths = np.stack([np.einsum("nkc,k->nc", meshes[:, idx], w) for idx, w in made], axis=1)
    meshes[:, IRIS_FIRST] = truths[:, 0]  # an iris point sitting exactly on the first landmark
    truths = truths + rng.normal(0, 0.1, truths.shape)
    rows = fit(meshes, truths, nearest=4)
    for (idx, w), (found, weights, residual) in zip(made, rows):
        got = dict(zip(found, weights))
        assert all(i < IRIS_FIRST for i in found)
        assert np.allclose([got.get(i, 0.0) for i in idx], w, atol=0.01), (got, w)
        assert min(weights) >= 0 and abs(sum(weights) - 1) < 1e-6
        assert residual < 0.3


def test_the_kept_correspondence_is_convex_and_leaves_the_irises_out():
    data = json.loads(CORRESPONDENCE.read_text())
    m = correspondence()
    assert m.shape == (51, 478) and data["frames"] >= 1000
    assert np.allclose(m.sum(axis=1), 1) and (m >= 0).all()
    assert not m[:, IRIS_FIRST:].any()
    assert np.median(data["rms_px"]) < 2.0


def test_scores_read_against_the_persons_own_rest():
    """A face whose brows MediaPipe reads at 0.8 at rest (arched brows) rests at 0 and reaches 1 at the top;
    a smile held two thirds of the time stays a smile; before `settle` frames the first stands for the rest not
    yet seen, so a raise in the first half second reads (lp_d3 winks in frame 11)."""
    levels = ScoreLevels(np.array([1.0, 1.0]), np.array([np.inf, np.inf]), settle=15)
    rng = np.random.default_rng(1)
    out = []
    for i in range(300):
        brows = 0.8 + rng.normal(0, 0.01) + (0.2 if i % 50 == 49 or i == 10 else 0.0)
        smile = 0.9 if i % 3 else 0.05
        out.append(levels(np.array([brows, smile])))
    out = np.array(out)
    assert (out[0] == 0).all() and out[10, 0] > 0.8 and np.median(out[1:10, 0]) < 0.1
    settled = out[60:]
    raised = np.arange(60, 300) % 50 == 49
    assert np.median(settled[~raised, 0]) < 0.05 and settled[raised, 0].min() > 0.9
    assert np.median(settled[np.arange(60, 300) % 3 != 0, 1]) > 0.85


def test_a_range_learnt_reads_a_small_raise_full_and_still_noise_low():
    """Brows MediaPipe lifts only 0.14 over their rest read near 1 against the face's own range (0.14 against
    the unlearnt top); a face whose score never moves keeps its noise low, the floor under its span."""
    rng = np.random.default_rng(2)
    levels = ScoreLevels(np.ones(2), np.array([0.15, 0.15]), settle=15)
    unlearnt = ScoreLevels(np.ones(2), np.array([np.inf, np.inf]), settle=15)
    raised = np.arange(400) % 40 >= 36
    raw = np.stack([0.04 + 0.14 * raised, 0.02 + 0.0 * raised], axis=1) + rng.normal(0, 0.01, (400, 2))
    read = np.array([levels(r) for r in raw])[100:]
    plain = np.array([unlearnt(r) for r in raw])[100:]
    up = raised[100:]
    assert np.median(read[up, 0]) > 0.8 and np.median(plain[up, 0]) < 0.2
    assert np.median(read[~up, 0]) < 0.1 and np.percentile(read[:, 1], 95) < 0.25


def test_ict_names_take_arkit_scores_and_merged_ones_give_both_halves():
    names = ["browInnerUp_L", "browInnerUp_R", "eyeBlink_L", "jawLeft", "cheekRaiser_L"]
    got = model_scores({"browInnerUp": 0.4, "eyeBlinkLeft": 0.7, "jawLeft": 0.1}, arkit_columns(names))
    assert got[:4].tolist() == [0.4, 0.4, 0.7, 0.1] and np.isnan(got[4])


@pytest.fixture(scope="module")
def brows_up(ict):
    """Performance 9 filmed as a webcam does: it raises its brows, blinks and talks."""
    from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook

    return list(Synthetic(ict, frames=240, seed=9, webcam=WebcamLook()))


def test_mediapipe_sees_the_brows_dlib_does_not(ict, brows_up):
    """Colour only, calibration on, as `retarget track` runs: with MediaPipe's points and scores the brows
    follow the truth (ad hoc: r 0.88 / 0.77, dlib's 0.0-0.1), and blinks and the jaw still do."""
    from rgbd_retarget.app.data import face_landmarker_model
    from rgbd_retarget.tracking.calibration import CalibrationOptions
    from rgbd_retarget.tracking.evaluation import evaluate
    from rgbd_retarget.tracking.tracker import Tracker

    face = np.arange(0, 9409)
    shapes = ("browInnerUp_L", "browOuterUp_L", "eyeBlink_L", "eyeBlink_R", "jawOpen")
    corr = {}
    for landmarks in ("mediapipe", "dlib"):
        tracker = Tracker(ict, face_region=face, calibration=CalibrationOptions(),
                          detector=face_landmarker_model() if landmarks == "mediapipe" else "dlib")
        with np.errstate(invalid="ignore", divide="ignore"):
            r = evaluate(tracker, ict, brows_up, face, skip=31, correlate=shapes)
        assert not r["lost"], r["lost"]
        corr[landmarks] = {k: float(np.nan_to_num(v)) for k, v in r["corr"].items()}
    mp, dl = corr["mediapipe"], corr["dlib"]
    for brow in ("browInnerUp_L", "browOuterUp_L"):
        assert mp[brow] >= 0.75 and mp[brow] >= dl[brow] + 0.4, corr
    assert min(mp["eyeBlink_L"], mp["eyeBlink_R"]) >= 0.85 and mp["jawOpen"] >= 0.7, corr


def test_a_look_down_is_not_read_as_a_blink(ict):
    """Performance 5 looks down for a second with its pupils in full view, which MediaPipe's blink scores read
    as a blink of 0.3-0.45: an eye whose pupil shows is as open as it shows (r(eyeBlink) 0.57 / 0.63 when the
    scores were heard as they came, ad hoc)."""
    from rgbd_retarget.app.data import face_landmarker_model
    from rgbd_retarget.tracking.calibration import CalibrationOptions
    from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook
    from rgbd_retarget.tracking.evaluation import evaluate
    from rgbd_retarget.tracking.fitter import FitWeights
    from rgbd_retarget.tracking.tracker import Tracker

    face = np.arange(0, 9409)
    frames = list(Synthetic(ict, frames=240, seed=5, webcam=WebcamLook()))
    tracker = Tracker(ict, face_region=face, calibration=CalibrationOptions(), detector=face_landmarker_model())
    # the score's cue draws the lids tighter than the image's; no cue asked (`shut_px` None) is none from either
    assert tracker.fit_weights.shut_px == FitWeights().shut_score_px < FitWeights().shut_px
    unheard = Tracker(ict, detector=face_landmarker_model(), fit_weights=FitWeights(shut_px=None))
    assert unheard.fit_weights.shut_px is None
    r = evaluate(tracker, ict, frames, face, skip=31, correlate=("eyeBlink_L", "eyeBlink_R"))
    assert not r["lost"] and min(r["corr"].values()) >= 0.8, r["corr"]


@pytest.mark.parametrize("frames", [5, 1000])
def test_what_a_detection_learnt_is_taken_up_by_another(frames):
    """A restarted landmark process takes up what the last one learnt (`Detection.learnt` / `relearn`): the next
    frame reads the same against the person's ranges, early in a session (fewer frames than the scores'
    `settle`) and once their window has filled."""
    from rgbd_retarget.app.data import face_landmarker_model
    from rgbd_retarget.tracking.tracker import Detection

    rng = np.random.default_rng(frames)
    first = Detection(face_landmarker_model())
    first.prepare()
    for _ in range(frames):
        first.levels(rng.uniform(0, 1, 52))
        first.shut.seen.append(rng.uniform(0, 1, 2))
    first.box.offset, first.box.detections = rng.uniform(-0.2, 0.2, 4), 7
    again = Detection(face_landmarker_model())
    again.relearn(first.learnt())
    raw = rng.uniform(0, 1, 52)
    np.testing.assert_array_equal(again.levels(raw), first.levels(raw))
    np.testing.assert_array_equal(again.shut.levels(), first.shut.levels())
    np.testing.assert_array_equal(again.box.offset, first.box.offset)
    assert again.box.detections == 7 and again.levels.count == first.levels.count
