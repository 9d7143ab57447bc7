"""Real faces (the data folder's real/ clips), tracked as `retarget track clip` tracks them, against the frames
labelled by looking (`tests/labels/real.json`): open eyes read open, shut ones shut, a smile more than none,
a wide-open mouth more than a closed one. `benchmarks/bench_real.py` prints the figures."""

import json
from pathlib import Path

import numpy as np
import pytest

from rgbd_retarget.app.data import data_dir, face_landmarker_model
from rgbd_retarget.tracking.calibration import CalibrationOptions
from rgbd_retarget.tracking.capture.video import VideoFile
from rgbd_retarget.tracking.tracker import Tracker

LABELS = json.loads((Path(__file__).with_name("labels") / "real.json").read_text())["clips"]


@pytest.mark.parametrize("landmarks", ("mediapipe", "dlib"))
@pytest.mark.parametrize("clip", sorted(LABELS))
def test_real_faces_read_as_labelled(ict, clip, landmarks):
    """The webcam clip's man (cap12) has small, shadowed eyes whose white shows no brighter than his skin: read
    against the image's fixed level they were shut all along (the larger eyeBlink 0.9 in 96 % of the frames).
    With MediaPipe's points and scores a pucker is read too (dlib's read 0.12 and 0.00), and lp_d3's raised brows
    (dlib's 0.00)."""
    labels = LABELS[clip]
    last = max(max(frames) for key, frames in labels.items())
    tracker = Tracker(ict, calibration=CalibrationOptions(),
                      detector=face_landmarker_model() if landmarks == "mediapipe" else "dlib")
    weights = {}
    for frame in VideoFile(data_dir() / "real" / clip):
        record = tracker.track(frame)
        weights[frame.index] = record["weights"] if record["status"] == "tracked" else None
        if frame.index == last:
            break

    def read(key, *names):
        return np.array([np.nan if weights[i] is None else max(weights[i][n] for n in names) for i in labels[key]])

    assert np.nanmedian(read("eyes_open", "eyeBlink_L", "eyeBlink_R")) <= 0.15
    if "eyes_shut" in labels:
        assert (read("eyes_shut", "eyeBlink_L", "eyeBlink_R") >= 0.5).all()
    if "smile" in labels:
        smiling = np.nanmedian(read("smile", "mouthSmile_L", "mouthSmile_R"))
        # WolfgangLanger's frames without a smile are a crying face, its mouth stretched wide: MediaPipe's raw
        # scores read it as more of a smile than her smile (0.85 against 0.80), and with them ours stand closer
        margin = 0.1 if landmarks == "mediapipe" else 0.15
        assert smiling >= 0.5 and smiling >= np.nanmedian(read("no_smile", "mouthSmile_L", "mouthSmile_R")) + margin
    if "jaw_open" in labels:
        assert np.nanmedian(read("jaw_open", "jawOpen")) >= np.nanmedian(read("mouth_closed", "jawOpen")) + 0.15
    if "pucker" in labels and landmarks == "mediapipe":
        puckered = np.nanmedian(read("pucker", "mouthPucker"))
        assert puckered >= 0.5 and puckered >= np.nanmedian(read("no_pucker", "mouthPucker")) + 0.3
    if "brows_raised" in labels and landmarks == "mediapipe":  # against her own range (`face_mesh.ScoreLevels`)
        brows = ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R")
        assert np.nanmedian(read("brows_raised", *brows)) >= 0.5 and np.nanmedian(read("brows_rest", *brows)) <= 0.15
    for side, shut, other in (("left", "eyeBlink_L", "eyeBlink_R"), ("right", "eyeBlink_R", "eyeBlink_L")):
        if f"wink_{side}" in labels and landmarks == "mediapipe":  # one eye shut (at its fullest), the other open
            winking = read(f"wink_{side}", shut)
            assert np.nanmax(winking) >= 0.85 and np.nanmedian(winking) >= 0.5, (side, winking)
            assert np.nanmedian(read(f"wink_{side}", other)) <= 0.2, side


def test_a_near_face_stays_tracked(ict):
    """A face twice as near (lp_d18's frames at twice their size): the fit's pixel error doubles with it
    (MediaPipe's points: 6.3 px median at a 100 px eye span), and the tracker takes the face as lost only where
    the error is large for the face's size, not at a fixed 8 px (at which most of these frames were lost)."""
    import cv2

    from rgbd_retarget.tracking.capture.frames import RGBDFrame
    from rgbd_retarget.tracking.tracker import TrackerOptions

    frames = []
    for frame in VideoFile(data_dir() / "real" / "lp_d18.mp4"):
        k = frame.intrinsics
        big = cv2.resize(frame.color, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
        twice = type(k)(2 * k.fx, 2 * k.fy, 2 * k.cx + 0.5, 2 * k.cy + 0.5, 2 * k.width, 2 * k.height)
        frames.append(RGBDFrame(big, np.zeros(big.shape[:2], np.float32), twice, frame.timestamp_ns, frame.index))
        if frame.index == 89:
            break
    tracked = {}
    for span in (TrackerOptions().max_residual_span, 0.0):
        tracker = Tracker(ict, calibration=CalibrationOptions(), detector=face_landmarker_model(),
                          options=TrackerOptions(max_residual_span=span))
        tracked[span] = sum(tracker.track(f)["status"] == "tracked" for f in frames)
    assert tracked[TrackerOptions().max_residual_span] == len(frames) and tracked[0.0] < 0.5 * len(frames), tracked
