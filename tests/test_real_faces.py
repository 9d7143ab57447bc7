"""Real faces (the data folder's real/ clips), tracked as `retarget track clip` tracks them, against the frames
labelled by looking (`tests/labels/real.json`): open eyes read open, shut ones shut, a smile more than none,
a wide-open mouth more than a closed one. `benchmarks/bench_real.py` prints the figures."""

import json
from pathlib import Path

import numpy as np
import pytest

from rgbd_retarget.app.data import data_dir
from rgbd_retarget.tracking.calibration import CalibrationOptions
from rgbd_retarget.tracking.capture.video import VideoFile
from rgbd_retarget.tracking.tracker import Tracker

LABELS = json.loads((Path(__file__).with_name("labels") / "real.json").read_text())["clips"]


@pytest.mark.parametrize("clip", sorted(LABELS))
def test_real_faces_read_as_labelled(ict, clip):
    """The webcam clip's man (cap12) has small, shadowed eyes whose white shows no brighter than his skin: read
    against the image's fixed level they were shut all along (the larger eyeBlink 0.9 in 96 % of the frames)."""
    labels = LABELS[clip]
    last = max(max(frames) for key, frames in labels.items())
    tracker = Tracker(ict, calibration=CalibrationOptions())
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
        assert smiling >= 0.5 and smiling >= np.nanmedian(read("no_smile", "mouthSmile_L", "mouthSmile_R")) + 0.15
    if "jaw_open" in labels:
        assert np.nanmedian(read("jaw_open", "jawOpen")) >= np.nanmedian(read("mouth_closed", "jawOpen")) + 0.15
