"""Real faces (the data folder's real/ clips), tracked as `retarget track clip` tracks them, against the frames
labelled by looking (`tests/labels/real.json`): open eyes read open, shut ones shut."""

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
def test_open_eyes_read_open_and_shut_ones_shut(ict, clip):
    """The webcam clip's man has small, shadowed eyes whose white shows no brighter than his skin: read against
    the image's fixed level they were shut all along (the larger eyeBlink 0.9 in 96 % of the frames)."""
    labels = LABELS[clip]
    last = max(labels["eyes_open"] + labels["eyes_shut"])
    tracker = Tracker(ict, calibration=CalibrationOptions())
    blink = {}
    for frame in VideoFile(data_dir() / "real" / clip):
        record = tracker.track(frame)
        blink[frame.index] = max(record["weights"]["eyeBlink_L"], record["weights"]["eyeBlink_R"]) \
            if record["status"] == "tracked" else np.nan
        if frame.index == last:
            break
    opened = np.array([blink[i] for i in labels["eyes_open"]])
    shut = np.array([blink[i] for i in labels["eyes_shut"]])
    assert np.median(opened) <= 0.15 and (opened <= 0.3).all(), opened
    assert (shut >= 0.5).all(), shut
