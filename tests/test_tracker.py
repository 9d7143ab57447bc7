"""The tracker against synthetic sequences with known pose and weights, and its robustness."""

import cv2
import numpy as np
import pytest

from rgbd_retarget.tracking.evaluation import evaluate, rotation_error_deg
from rgbd_retarget.tracking.fitter import Fitter, box_qp
from rgbd_retarget.tracking.capture.frames import RGBDFrame
from rgbd_retarget.tracking.capture.synthetic import Synthetic
from rgbd_retarget.tracking.tracker import Tracker

FACE = np.arange(0, 9409)  # ICT "full face area"


@pytest.fixture(scope="module")
def sequence(ict):
    return list(Synthetic(ict, frames=90, seed=5))


def run(ict, sequence, landmark_noise=None):
    r = evaluate(Tracker(ict, face_region=FACE), ict, sequence, FACE, landmark_noise)
    assert not r["lost"], r["lost"]
    return r


def test_tracking_with_true_landmarks_and_1_5px_noise(ict, sequence):
    r = run(ict, sequence, landmark_noise=1.5)
    assert r["rot"] <= 1.5 and r["trans"] <= 0.003 and r["rms"] <= 0.0015, r  # the bounds
    assert r["corr"]["jawOpen"] >= 0.95 and r["mae"] <= 0.05, r  # (two blinks in 90 frames: too few to correlate)


def test_tracking_with_the_detector_in_the_loop(ict, sequence):
    r = run(ict, sequence)
    assert r["rot"] <= 1.5 and r["trans"] <= 0.003 and r["rms"] <= 0.0015 and r["mae"] <= 0.05, r
    # dlib's points sit a little off the model's landmark vertices (a bias calibration measures, off here), and
    # more so as the mouth opens: r(jawOpen) 0.956 over the benchmark's 240 frames, 0.94 over these 90
    assert r["corr"]["jawOpen"] >= 0.9, r


def test_detects_only_when_lost_and_the_box_keeps_its_size(ict, sequence):
    """The whole-frame detector runs once, the region check every `confirm_every` frames, and the box the
    predictor starts from stays the size a fresh detection would give (it must not feed on its own points)."""
    from rgbd_retarget.tracking.detector import Dlib68

    class Counting(Dlib68):
        calls = {"find": 0, "find_near": 0}
        boxes = []

        def find(self, gray):
            self.calls["find"] += 1
            return super().find(gray)

        def find_near(self, gray, box):
            self.calls["find_near"] += 1
            self.calls["find"] -= 1  # it runs `find` on the region
            return super().find_near(gray, box)

        def landmarks_with_spread(self, gray, box):
            self.boxes.append(box)
            return super().landmarks_with_spread(gray, box)

    detector = Counting()
    tracker = Tracker(ict, face_region=FACE, detector=detector)
    records = [tracker.track(frame) for frame, _ in sequence]
    assert all(r["status"] == "tracked" for r in records)
    assert detector.calls == {"find": 1, "find_near": (len(sequence) - 1) // tracker.options.confirm_every}
    widths = np.array([b[2] - b[0] for b in detector.boxes])
    heights = np.array([b[3] - b[1] for b in detector.boxes])
    # dlib's own boxes come in steps of a fifth in size, and the landmarks' bounds narrow as the head turns:
    # within about a step and a half of a fresh detection on the same frame (a box that fed on the predictor's
    # own points grew to 1.8 times it in these 90 frames)
    fresh = np.array([Dlib68().find(cv2.cvtColor(f.color, cv2.COLOR_RGB2GRAY))[0] for f, _ in sequence[::15]])
    ratio = widths[::15] / (fresh[:, 2] - fresh[:, 0])
    assert 0.7 < ratio.min() and ratio.max() < 1.4, ratio
    assert np.abs(heights / widths - 1).max() < 0.25  # and square, as the detector's are
    # nor does a confirmation move it: dlib's own box sat 7-16 % of a width from the carried one here, and the
    # predictor's points jumped with it every tenth frame; the head's own motion moves it up to 4.4 %
    boxes = np.array(detector.boxes, dtype=float)
    jumps = np.abs(np.diff(boxes, axis=0)).max(axis=1) / widths[1:]
    assert jumps.max() < 0.06, jumps.round(3)


def test_unobserved_shapes_stay_at_zero(ict, sequence):
    tracker = Tracker(ict, face_region=FACE)
    records = [tracker.track(frame) for frame, _ in sequence[:10]]
    for name in tracker.fit_weights.unobserved:
        assert all(r["weights"][name] == 0.0 for r in records)
    assert any(r["weights"]["jawOpen"] > 0 for r in records)


def test_the_depth_term_has_nothing_to_correct_at_the_truth(ict, sequence):
    """At the true pose and weights each depth sample meets the surface it lies on: none sits where the depth
    shows something in front of it (the inside of a nostril, a lid behind its lashes), whose pull would move
    the fit off the truth."""
    fitter = Fitter(ict, face_region=FACE)
    residuals = []
    for frame, truth in sequence[::6]:
        r, t = np.array(truth["pose"]["R"]), np.array(truth["pose"]["t"])
        x = fitter.points(ict.weight_vector(truth["weights"])[fitter.active]) @ r.T + t
        idx, q, n = fitter._depth_pairs(x, fitter.n0 @ r.T, frame.depth, frame.intrinsics)
        residuals.append(np.abs(((x[idx] - q) * n).sum(axis=1)))
    residuals = np.concatenate(residuals)
    # the depth's own noise: 0.6 mm at half a metre and 1 mm steps (when samples hidden behind the skin or
    # the lashes were drawn, 8 % of them were 3 to 70 mm off, a quarter of those near enough to pull)
    assert np.percentile(residuals, 99) < 0.003, np.percentile(residuals, [50, 90, 99])


def test_a_doubtful_landmark_weighs_less(ict, sequence):
    """The detector's spread enters the fit as noise: one landmark thrown 12 px off moves the fit less when the
    detector says it doubts that point by as much."""
    fitter = Fitter(ict, face_region=FACE)
    frame, truth = sequence[60]
    r, t = np.array(truth["pose"]["R"]), np.array(truth["pose"]["t"])
    w_true = ict.weight_vector(truth["weights"])
    uv = frame.intrinsics.project(ict.landmark_positions(ict.evaluate(w_true)) @ r.T + t)
    corner = 48 - 17  # the right mouth corner among the 51
    clean = fitter.fit(uv, frame.depth, frame.intrinsics, r, t, w_true).weights
    uv[corner] += (12.0, 0.0)
    spread = np.zeros(51)
    spread[corner] = 12.0
    moved = [np.abs(fitter.fit(uv, frame.depth, frame.intrinsics, r, t, w_true, spread=s).weights - clean).sum()
             for s in (None, spread)]
    assert moved[1] < 0.5 * moved[0], moved


def test_the_detector_reports_its_spread(sequence):
    from rgbd_retarget.tracking.detector import Dlib68

    gray = cv2.cvtColor(sequence[40][0].color, cv2.COLOR_RGB2GRAY)
    three, one = Dlib68(), Dlib68(framings=[(1.0, 0.0, 0.0)])
    box = three.find(gray)[0]
    points, spread = three.landmarks_with_spread(gray, box)
    assert points.shape == (68, 2) and spread.shape == (68,)
    assert (spread >= 0).all() and 0 < np.median(spread) < 5  # pixels: the framings agree to a few
    assert np.abs(one.landmarks_with_spread(gray, box)[1]).max() == 0.0


def frame_like(frame, **changes):
    fields = dict(color=frame.color, depth=frame.depth, intrinsics=frame.intrinsics, timestamp_ns=frame.timestamp_ns,
                  index=frame.index)
    fields.update(changes)
    return RGBDFrame(**fields)


def detector(landmarks: str):
    from rgbd_retarget.app.data import face_landmarker_model

    return face_landmarker_model() if landmarks == "mediapipe" else "dlib"


@pytest.mark.parametrize("landmarks", ["dlib", "mediapipe"])
def test_no_face_is_lost_and_eases_to_neutral(ict, sequence, landmarks):
    tracker = Tracker(ict, face_region=FACE, detector=detector(landmarks))
    for frame, _ in sequence[:10]:
        tracker.track(frame)
    before = sum(tracker.last["weights"].values())
    blank = np.full_like(sequence[0][0].color, 110)
    records = [tracker.track(frame_like(f, color=blank)) for f, _ in sequence[10:20]]
    assert all(r["status"] == "lost" for r in records)
    after = sum(records[-1]["weights"].values())
    assert before > 0.2 and after < 0.2 * before
    assert tracker.track(sequence[20][0])["status"] == "tracked"  # and it finds the face again


@pytest.mark.parametrize("landmarks", ["dlib", "mediapipe"])
def test_of_two_faces_the_nearer_is_tracked_and_held(ict, sequence, landmarks):
    """The user, near (a big face, in dim light), and someone farther off whose smaller face dlib scores higher
    (1.45 against 1.28 here): the tracker takes the nearer and keeps it, colour only, over its confirmations."""
    from rgbd_retarget.tracking.capture.frames import Intrinsics

    k = Intrinsics.from_fov(1280, 480, 90.0)
    records = []
    tracker = Tracker(ict, face_region=FACE, calibration=None, detector=detector(landmarks))
    for frame, _ in sequence[:25]:
        canvas = np.full((480, 1280, 3), 110, np.uint8)
        canvas[:, :640] = (0.6 * frame.color + 0.4 * 110).astype(np.uint8)
        canvas[90:390, 800:1200] = cv2.resize(sequence[0][0].color, (400, 300))
        records.append(tracker.track(frame_like(frame, color=canvas, depth=np.zeros((480, 1280), np.float32),
                                                intrinsics=k)))
    assert all(r["status"] == "tracked" for r in records)
    assert all(max(p[0] for p in r["landmarks2d"] if p is not None) < 640 for r in records)  # the near face, always


@pytest.mark.parametrize("depth", ["zeros", "nan", "holes"])
def test_bad_depth_falls_back_to_landmarks(ict, sequence, depth):
    tracker = Tracker(ict, face_region=FACE)
    rng = np.random.default_rng(1)
    errors = []
    for frame, truth in sequence[:30]:
        d = frame.depth.copy()
        if depth == "zeros":
            d[:] = 0
        elif depth == "nan":
            d[:] = np.nan
        else:
            d[rng.random(d.shape) < 0.8] = 0
        rec = tracker.track(frame_like(frame, depth=d))
        assert rec["status"] == "tracked"
        errors.append(rotation_error_deg(np.array(rec["pose"]["R"]), np.array(truth["pose"]["R"])))
    # landmarks alone fix the pose only to a few degrees (depth along the ray trades against face shape);
    # a fifth of the depth pixels is already enough to pin it
    assert np.median(errors) < (3.0 if depth == "holes" else 10.0)


def test_sudden_head_turn(ict, sequence):
    tracker = Tracker(ict, face_region=FACE)
    frames = [f for f, _ in sequence]
    truths = [t for _, t in sequence]
    order = list(range(0, 10)) + list(range(60, 70))  # jump 50 frames ahead mid-stream
    for n, i in enumerate(order):
        rec = tracker.track(frame_like(frames[i], timestamp_ns=n * 33_333_333, index=n))
    assert rec["status"] == "tracked"
    assert rotation_error_deg(np.array(rec["pose"]["R"]), np.array(truths[69]["pose"]["R"])) < 3.0


def test_duplicated_and_out_of_order_frames(ict, sequence):
    tracker = Tracker(ict, face_region=FACE)
    for frame, _ in sequence[:8]:
        last = tracker.track(frame)
    again = tracker.track(sequence[7][0])  # duplicate
    assert again["weights"] == last["weights"] and again["pose"] == last["pose"]
    old = tracker.track(sequence[2][0])  # older than the last one: fitted alone, state untouched
    assert old["status"] == "tracked" and old["timestamp_ns"] == sequence[2][0].timestamp_ns
    assert tracker.last["timestamp_ns"] == sequence[7][0].timestamp_ns
    assert tracker.track(sequence[8][0])["status"] == "tracked"


@pytest.mark.parametrize("nod_deg", (0, 10))
def test_a_jaw_that_opens_as_the_head_nods_is_read_in_one_fit(ict, nod_deg):
    """From colour alone, one frame's fit from the last pose and a closed mouth: a jaw opening to 0.7 moves the
    lower landmarks as a nod would. Weights and pose solved in turn, the pose took half of it (jawOpen 0.32-0.35,
    the head 2.5-5.5° off); together, 0.66-0.68 and 0.3-0.5°."""
    from scipy.spatial.transform import Rotation

    from rgbd_retarget.render.camera import MODEL_TO_CAMERA, Intrinsics

    k = Intrinsics.from_fov(640, 480, 60.0)
    w = ict.weight_vector({"jawOpen": 0.7})
    r, t = Rotation.from_euler("x", nod_deg, degrees=True).as_matrix() @ MODEL_TO_CAMERA, np.array([0, 0, 0.5])
    uv = k.project(ict.landmark_positions(ict.evaluate(w)) @ r.T + t)
    fit = Fitter(ict, gaze=False).fit(uv, None, k, MODEL_TO_CAMERA, t, np.zeros(ict.n_shapes))
    assert abs(fit.weights[ict.index("jawOpen")] - 0.7) < 0.06 and rotation_error_deg(fit.rotation, r) < 1.0


def test_box_qp_matches_an_active_set_solver():
    from scipy.optimize import lsq_linear

    rng = np.random.default_rng(0)
    a = rng.normal(size=(80, 20))
    b = rng.normal(size=80)
    ref = lsq_linear(a, b, bounds=(0, 1), method="bvls").x
    assert 0 < ((ref > 1e-9) & (ref < 1 - 1e-9)).sum() < 20  # some weights at a bound, some free
    for start in (np.zeros(20), np.ones(20), rng.uniform(0, 1, 20), ref):
        np.testing.assert_allclose(box_qp(a.T @ a, a.T @ b, start), ref, atol=1e-8)
    # the first five unbounded (the fitter's pose increment beside the weights)
    lo, hi = np.r_[np.full(5, -np.inf), np.zeros(15)], np.r_[np.full(5, np.inf), np.ones(15)]
    ref = lsq_linear(a, b, bounds=(lo, hi), method="bvls").x
    assert (ref[:5] < 0).any()  # where a weight could not go
    np.testing.assert_allclose(box_qp(a.T @ a, a.T @ b, np.zeros(20), lo=lo, hi=hi), ref, atol=1e-8)


def test_track_verb_writes_one_record_per_frame(tmp_path, capsys):
    import json

    from rgbd_retarget.app.cli import main

    assert main(["synth", "-o", str(tmp_path / "s"), "--frames", "6"]) == 0
    assert main(["track", str(tmp_path / "s"), "-o", str(tmp_path / "t.jsonl")]) == 0
    lines = [json.loads(l) for l in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert [l["frame"] for l in lines] == list(range(6))
    # (no pupils2d: while calibration collects its neutral second the eyes are taken to look ahead)
    assert set(lines[0]) == {"frame", "timestamp_ns", "status", "pose", "weights", "landmarks2d", "timings_ms", "gaze",
                            "calibration"}
    assert lines[0]["calibration"] == "calibrating"
    assert len(lines[0]["landmarks2d"]) == 68 and len(lines[0]["weights"]) == 57


def test_track_verb_calibrates_unless_told_not_to(tmp_path, capsys):
    from rgbd_retarget.app.cli import main

    assert main(["synth", "-o", str(tmp_path / "s"), "--frames", "5", "--identity", "0"]) == 0
    assert main(["track", str(tmp_path / "s"), "-o", str(tmp_path / "t.jsonl"), "--calibrate-seconds", "0.1"]) == 0
    assert "calibrated to the face" in capsys.readouterr().out
    assert main(["track", str(tmp_path / "s"), "-o", str(tmp_path / "u.jsonl"), "--no-calibrate"]) == 0
    assert "calibrated" not in capsys.readouterr().out
    assert main(["track", str(tmp_path / "s"), "-o", str(tmp_path / "v.jsonl"), "--calibrate-seconds", "0"]) == 2
    assert "--calibrate-seconds" in capsys.readouterr().err and not (tmp_path / "v.jsonl").exists()


def test_a_tracker_process_gives_the_same_records(ict, sequence):
    from rgbd_retarget.tracking.process import TrackerProcess

    local, remote = Tracker(ict, face_region=FACE), TrackerProcess(ict, face_region=FACE)
    try:
        for frame, _ in sequence[:4]:
            a, b = local.track(frame), remote.track(frame)
            assert a["status"] == b["status"] == "tracked"
            assert a["weights"] == pytest.approx(b["weights"], abs=1e-9)
            np.testing.assert_allclose(a["pose"]["t"], b["pose"]["t"], atol=1e-12)
        broken = sequence[0][0]
        broken = type(broken)(broken.color, broken.depth, broken.intrinsics, broken.timestamp_ns, broken.index)
        broken.depth = broken.depth[:10]  # changed after its checks: the child's own check refuses it
        with pytest.raises(RuntimeError, match="in the tracker process"):
            remote.track(broken)
    finally:
        remote.close()
    assert not remote._process.is_alive()


def test_a_tracker_process_that_dies_is_restarted(ict, sequence):
    import os
    import signal

    from rgbd_retarget.tracking.process import TrackerProcess

    remote = TrackerProcess(ict, face_region=FACE)
    try:
        for frame, _ in sequence[:2]:
            assert remote.track(frame)["status"] == "tracked"
        first = remote._process.pid
        os.kill(first, signal.SIGKILL)  # as the kernel's out-of-memory killer would
        record = remote.track(sequence[2][0])  # noticed on the next frame, restarted, the frame tracked
        assert record["status"] == "tracked" and remote.restarts == 1 and remote._process.pid != first
        assert remote.recoveries_s[0] < 30
        assert remote.track(sequence[3][0])["status"] == "tracked"
    finally:
        remote.close()


def test_a_tracker_process_with_two_frames_in_flight(ict, sequence):
    """One frame's landmarks are found while the one before is fitted: the records come back in order, each its
    own frame's, as accurate as one frame at a time (whose box follows the fit one frame sooner), and a
    landmark process killed with two frames in flight is started again with both and with what it had learnt
    of the face (its box's place: started without it, mid-performance, the weights erred 0.021-0.023 against
    0.011 here, the CI run's failure)."""
    import os
    import signal

    from rgbd_retarget.tracking.process import TrackerProcess

    frames, truths = [f for f, _ in sequence[:40]], [t for _, t in sequence[:40]]

    def score(records):
        assert [r["frame"] for r in records] == [f.index for f in frames]
        assert all(r["status"] == "tracked" for r in records)
        w = np.array([ict.weight_vector(r["weights"]) for r in records])
        wt = np.array([ict.weight_vector(t["weights"]) for t in truths])
        rot = [rotation_error_deg(np.array(r["pose"]["R"]), np.array(t["pose"]["R"])) for r, t in zip(records, truths)]
        return float(np.abs(w - wt).mean()), float(np.mean(rot))

    remote = TrackerProcess(ict, face_region=FACE)
    try:
        one_at_a_time = score([remote.track(f) for f in frames])
        remote.close()
        remote = TrackerProcess(ict, face_region=FACE)
        records, first = [], remote._detector.pid
        for i, frame in enumerate(frames):
            remote.submit(frame)
            if i == 0:
                continue
            with pytest.raises(RuntimeError, match="in flight"):
                remote.submit(frame)  # a third: refused, and nothing sent
            if i == 20:
                os.kill(first, signal.SIGKILL)  # with frames 19 and 20 in flight
            records.append(remote.receive())
        records.append(remote.receive())
        assert remote.restarts == 1 and remote._detector.pid != first
        in_flight = score(records)
    finally:
        remote.close()
    assert in_flight[0] <= one_at_a_time[0] + 0.006 and in_flight[1] <= one_at_a_time[1] + 0.3, \
        (in_flight, one_at_a_time)


def test_a_long_recording_is_tracked_in_two_processes(tmp_path, capsys, monkeypatch):
    """`retarget track` on a recording long enough (`PROCESSES_FROM`) finds one frame's landmarks while the one
    before is fitted: the same records as in one process (`--processes 1`), in order, the calibration made and
    said."""
    import json

    from rgbd_retarget.app.cli import main
    from rgbd_retarget.app.sessions import verbs

    assert main(["synth", "-o", str(tmp_path / "s"), "--frames", "8", "--identity", "0"]) == 0
    track = ["track", str(tmp_path / "s"), "--calibrate-seconds", "0.1", "-o"]
    monkeypatch.setattr(verbs, "PROCESSES_FROM", 8)  # as long as the recording
    assert main(track + [str(tmp_path / "one.jsonl"), "--processes", "1"]) == 0
    assert "two cores" not in capsys.readouterr().out
    assert main(track + [str(tmp_path / "two.jsonl")]) == 0
    out = capsys.readouterr().out
    assert "8 of 8 frames tracked" in out and "two cores" in out and "calibrated to the face" in out, out
    def records(name):
        return [json.loads(line) for line in (tmp_path / name).read_text().splitlines()]

    one, two = records("one.jsonl"), records("two.jsonl")
    assert [r["frame"] for r in two] == list(range(8))
    assert [r["calibration"] for r in two] == [r["calibration"] for r in one]
    for a, b in zip(one, two):
        assert a["weights"] == pytest.approx(b["weights"], abs=1e-9)
        np.testing.assert_allclose(a["pose"]["t"], b["pose"]["t"], atol=1e-12)
    # and as a user brings one: a real clip, colour only, MediaPipe's points
    from rgbd_retarget.app.data import data_dir

    clip = str(data_dir() / "real" / "bbaf2n.mpg")
    for way in ("1", "2"):
        assert main(["track", clip, "-o", str(tmp_path / f"clip{way}.jsonl"), "--processes", way]) == 0
    assert "75 of 75 frames tracked" in capsys.readouterr().out
    one, two = records("clip1.jsonl"), records("clip2.jsonl")
    assert [r["frame"] for r in two] == list(range(75))
    for a, b in zip(one, two):
        assert a["weights"] == pytest.approx(b["weights"], abs=1e-9)
