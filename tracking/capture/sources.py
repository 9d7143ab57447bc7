"""Opening a frame source by name: `oak[:ID]`, `webcam[:N]`, a recording folder, a TUM RGB-D folder, or a
video file."""

from __future__ import annotations

import time
from pathlib import Path

from rgbd_retarget.keyshapes.errors import InputError


def open_camera(spec: str, width: int = 640, height: int = 480, fps: float = 30.0, calibration=None, on_event=print):
    """A live camera: "oak", "oak:DEVICE_ID", "webcam" or "webcam:N"."""
    kind, _, arg = spec.partition(":")
    if kind == "oak":
        from .oak import OakCamera

        return OakCamera(arg or None, width, height, fps, on_event=on_event)
    if kind == "webcam":
        from .webcam import Webcam

        try:
            device = int(arg) if arg else 0
        except ValueError:
            raise InputError(f"--camera {spec}: the webcam number must be an integer, e.g. webcam:1") from None
        return Webcam(device, width, height, calibration)
    raise InputError(f"--camera {spec}: unknown camera; use oak, oak:ID, webcam or webcam:N")


def open_recording(path, strict: bool = False, fov: float | None = None):
    """A recorded sequence: this project's format (meta.json), the TUM RGB-D layout (rgb.txt) or a video file
    (colour only, intrinsics from the horizontal field of view `fov`, degrees; default a webcam's). Damaged
    frames of this project's format are skipped and listed in `damaged`; `strict` refuses them instead."""
    from .recording import Recording
    from .tum import TumSequence
    from .video import SUFFIXES, VideoFile
    from .webcam import NOMINAL_FOV_DEG

    path = Path(path)
    if path.suffix.lower() in SUFFIXES and not path.is_dir():
        return VideoFile(path, NOMINAL_FOV_DEG if fov is None else fov)
    if fov is not None:
        raise InputError(f"--fov is for a video file; {path} is a recording, which has its own intrinsics")
    if (path / "rgb.txt").is_file() and not (path / "meta.json").exists():
        return TumSequence(path)
    return Recording(path, strict=strict)


class Paced:
    """A recorded source delivered at its own timestamps, as the camera that recorded it delivered it (`speed`
    2 twice as fast): a replay then shows what a live session shows, frames that come while the last is still
    being worked on being dropped by the session, not queued. `fps` is the recording's own rate."""

    def __init__(self, source, speed: float = 1.0):
        if not speed > 0:
            raise InputError(f"--speed {speed}: must be a positive number, e.g. 0.5 or 2")
        self.source, self.speed, self.intrinsics = source, float(speed), source.intrinsics
        self.fps = getattr(source, "fps", 30.0)
        self.damaged = getattr(source, "damaged", {})

    def __len__(self):
        return len(self.source)

    def __iter__(self):
        start = first = None
        for frame in self.source:
            if start is None:
                start, first = time.perf_counter(), frame.timestamp_ns
            time.sleep(max(0.0, start + (frame.timestamp_ns - first) * 1e-9 / self.speed - time.perf_counter()))
            yield frame

    def close(self):
        self.source.close()


def open_replay(path, every_frame: bool = False, speed: float = 1.0, strict: bool = False,
                fov: float | None = None):
    """A recording as `retarget replay`, the demo and the benchmarks play it: at its own timestamps like a camera
    (`speed` times as fast), or with `every_frame` every frame as fast as the session takes them (offline)."""
    recording = open_recording(path, strict=strict, fov=fov)
    if every_frame:
        if speed != 1.0:
            raise InputError("--speed paces a replay; --every-frame does not pace it: give one or the other")
        return recording
    return Paced(recording, speed)
