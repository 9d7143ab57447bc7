"""A video file (mp4, mov, webm, avi, mpg) as a colour-only frame source: each frame at the time the container
gives it, intrinsics from an assumed horizontal field of view. Depth is all zero, so the tracker fits from
landmarks alone, as for a webcam."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from rgbd_retarget.keyshapes.errors import InputError

from .frames import Intrinsics, RGBDFrame
from .webcam import NOMINAL_FOV_DEG

# FFmpeg's own lines ("moov atom not found") would stand beside the one line a bad file gets; it reads this when
# OpenCV first opens a video, and a user's own setting wins
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
SUFFIXES = (".mp4", ".m4v", ".mov", ".webm", ".mkv", ".avi", ".mpg", ".mpeg")


class VideoFile:
    """`VideoFile("clip.mp4", fov=60)`: frames in order, `timestamp_ns` from the container's clock (the frame's
    presentation time; where a container gives none or one that does not advance, the last plus one frame at its
    rate), `fps` the container's rate. A file that cannot be opened or whose first frame cannot be decoded is
    refused in one line."""

    def __init__(self, path, fov: float = NOMINAL_FOV_DEG):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file; check the path")
        if not 10.0 <= fov <= 170.0:
            raise InputError(f"--fov {fov:g}: a camera's horizontal field of view in degrees, e.g. 60 for a webcam")
        self.capture = cv2.VideoCapture(str(self.path))
        ok, first = self.capture.read() if self.capture.isOpened() else (False, None)
        if not ok or first is None:
            self.capture.release()
            raise InputError(f"{self.path}: cannot decode this video (OpenCV's FFmpeg reads no frame from it); "
                             "check the file, or convert it: ffmpeg -i IN -c:v libx264 out.mp4")
        self._first = first
        h, w = first.shape[:2]
        self.intrinsics = Intrinsics.from_fov(w, h, fov)
        rate = self.capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(rate) if 1 <= rate <= 240 else 30.0
        self.frames = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT)) or 0  # the container's word; may be off
        self.damaged: dict = {}

    def __len__(self) -> int:
        return self.frames

    def __iter__(self):
        step = int(round(1e9 / self.fps))
        index, last = 0, None
        bgr = self._first
        while bgr is not None:
            stamp = int(round(self.capture.get(cv2.CAP_PROP_POS_MSEC) * 1e6))
            if last is not None and stamp <= last:
                stamp = last + step
            last = stamp
            k = self.intrinsics
            if bgr.shape[:2] != (k.height, k.width):  # a stream that changes size mid-way: keep the first's
                bgr = cv2.resize(bgr, (k.width, k.height), interpolation=cv2.INTER_AREA)
            yield RGBDFrame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.zeros((k.height, k.width), np.float32), k,
                            stamp, index)
            index += 1
            ok, bgr = self.capture.read()
            if not ok:
                bgr = None
        self.frames = index

    def close(self):
        self.capture.release()
