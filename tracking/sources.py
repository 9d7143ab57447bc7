"""Opening a frame source by name: `oak[:ID]`, `webcam[:N]`, a recording folder, or a TUM RGB-D folder."""

from __future__ import annotations

import time
from pathlib import Path

from keyshapes.errors import InputError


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


def open_recording(path, strict: bool = False):
    """A recorded sequence: this project's format (meta.json) or the TUM RGB-D layout (rgb.txt). Damaged
    frames of this project's format are skipped and listed in `damaged`; `strict` refuses them instead."""
    from .recording import Recording
    from .tum import TumSequence

    path = Path(path)
    if (path / "rgb.txt").is_file() and not (path / "meta.json").exists():
        return TumSequence(path)
    return Recording(path, strict=strict)


class Paced:
    """Any frame source delivered at a camera's rate (`fps`), as a live camera would: a replay or the demo then
    measures what a live session shows (frames that come while the last is still being worked on are dropped
    by the session, not queued)."""

    def __init__(self, source, fps: float = 30.0):
        self.source, self.fps, self.intrinsics = source, fps, source.intrinsics
        self.damaged = getattr(source, "damaged", {})

    def __len__(self):
        return len(self.source)

    def __iter__(self):
        start = time.perf_counter()
        for i, frame in enumerate(self.source):
            time.sleep(max(0.0, start + i / self.fps - time.perf_counter()))
            yield frame

    def close(self):
        self.source.close()
