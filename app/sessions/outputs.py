"""Where a session's frames go: PNG frames, MP4 video, and the VMC protocol over OSC/UDP.

Every output has `write(item)` and `close()`; an item is a dict with the frame's record (the tracker's JSON,
with the frame's index and capture time) and the pictures made for it ("camera", "fit", "avatar",
"side_by_side"). Outputs keep the source's time, not the session's pace: the session calls `begin(first_ns,
fps)` with its first frame's capture time and the source's rate before the first item, and `end(last_ns)` with
the newest frame's capture time before `close()`, on outputs that have them.
"""

from __future__ import annotations

import errno
import math
import os
import queue
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from rgbd_retarget.keyshapes.arkit import to_arkit
from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.render.camera import MODEL_TO_CAMERA
from rgbd_retarget.render.images import save_png

VMC_PORT = 39539


class SinceStart:
    """For outputs that give a frame's capture time from the session's first frame (`begin`; an output never
    begun counts from the first frame it gets)."""

    first_ns = None

    def begin(self, first_ns: int, fps: float) -> None:
        self.first_ns = first_ns

    def since_start_s(self, record: dict) -> float:
        if self.first_ns is None:
            self.first_ns = record["timestamp_ns"]
        return (record["timestamp_ns"] - self.first_ns) * 1e-9


class FramesOutput(SinceStart):
    """PNG frames of one picture (default the side-by-side), each named by its source frame's index and its
    capture time from the session's start, `DIR/000042_001400ms.png`: a frame the session dropped has no file."""

    def __init__(self, folder, picture: str = "side_by_side"):
        self.folder, self.picture = Path(folder), picture
        self.label = str(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count = 0

    def write(self, item: dict) -> None:
        record = item["record"]
        ms = max(0, round(1000 * self.since_start_s(record)))
        save_png(self.folder / f"{record['frame']:06d}_{ms:06d}ms.png", item[self.picture])
        self.count += 1

    def close(self) -> None:
        pass


class Timeline:
    """The frames of a video at `fps` from `first_ns`: frame n is shown at `first_ns + n / fps` and shows what
    was tracked from the newest frame captured at or before then."""

    def __init__(self, first_ns: int, fps: float):
        self.first_ns, self.fps = int(first_ns), float(fps)

    def slot(self, timestamp_ns: int) -> int:
        """The first video frame shown at or after `timestamp_ns` (a thirtieth of a frame's tolerance, for
        timestamps rounded to a clock's tick)."""
        return max(0, math.ceil((timestamp_ns - self.first_ns) * 1e-9 * self.fps - 0.03))

    def seconds(self, frames: int) -> float:
        return frames / self.fps


class VideoOutput:
    """An MP4 of one picture through OpenCV's writer, written to a temporary name and renamed on close.

    The video keeps the source's time: it runs at the source's rate (`begin`), and its frame at time t shows the
    picture made from the newest frame captured at or before t, so a frame the session dropped repeats the
    picture before it and the video lasts as long as the session's source, to the frame (`end`). `fps` fixes
    the rate instead; an output never begun places its first picture at its start. `count` is the frames in the
    file, `pictures` the new pictures among them, `repeated` the rest.

    The frames are encoded on a thread of the output's own (OpenCV lets Python's lock go while it encodes), so
    the session renders the next frame meanwhile: a 1600x480 side-by-side frame took ~8 ms to encode here, which
    the session's main thread no longer waits for (two pictures may wait; a third waits for room). `busy_s`
    holds each picture's encoding time, its repeats included. An error the encoder meets is raised by the next
    `write` (or `close`).

    OpenCV's writer does not report a full disk: it drops the frames and, with no room for the index written
    at the end, leaves a file nothing plays. So the output watches the free space and, when less than
    `RESERVE_FRAMES` frames' worth (or 4 MB) is left, closes the video while it still can and raises ENOSPC:
    the session stops this output alone and the MP4 plays, up to that frame."""

    RESERVE_FRAMES = 30

    def __init__(self, path, fps: float | None = None, picture: str = "side_by_side"):
        self.path, self.fps, self.picture = Path(path), fps, picture
        self.label = str(self.path)
        if self.path.suffix.lower() not in (".mp4", ".avi"):
            raise InputError(f"{path}: name the video .mp4 (or .avi)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.part{self.path.suffix}")
        self.writer = None
        self.timeline = None
        self.held = None  # (first frame it is shown in, picture): shown until a newer picture's frame comes
        self.count = self.pictures = 0
        self.busy_s = []
        self._queue, self._thread, self._error = queue.Queue(maxsize=2), None, None

    @property
    def repeated(self) -> int:
        return self.count - self.pictures

    def begin(self, first_ns: int, fps: float) -> None:
        self.timeline = Timeline(first_ns, self.fps or fps)

    def write(self, item: dict) -> None:
        self._raise()
        stamp = item["record"]["timestamp_ns"]
        if self.timeline is None:
            self.begin(stamp, 30.0)
        slot = self.timeline.slot(stamp)
        if self.held is not None and slot > self.held[0]:
            self._send(self.held[1], slot - self.held[0])
        if self.held is None or slot >= self.held[0]:  # a newer picture for the same frame replaces the held one
            self.held = (0 if self.held is None else slot, item[self.picture])

    def end(self, last_ns: int | None = None) -> None:
        """Show the held picture up to the frame of `last_ns` (the newest frame the source gave), or once."""
        if self.held is not None:
            last = self.held[0] if last_ns is None else max(self.held[0], self.timeline.slot(last_ns))
            self._send(self.held[1], last + 1 - self.held[0])
            self.held = None

    def _send(self, image: np.ndarray, times: int) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._encode_all, name=f"encode {self.path.name}", daemon=True)
            self._thread.start()
        self._queue.put((image, times))  # a new array each frame: the session does not write into it again

    def _raise(self) -> None:
        error, self._error = self._error, None
        if error is not None:
            raise error

    def _encode_all(self) -> None:
        failed = False
        while (job := self._queue.get()) is not None:
            if failed:
                continue  # after an error, only drained: the session drops this output at its next write
            t = time.perf_counter()
            try:
                self._encode(*job)
            except Exception as exc:  # any: a thread that died here would leave `write` waiting for room
                self._error, failed = exc, True
            self.busy_s.append(time.perf_counter() - t)

    def _encode(self, image: np.ndarray, times: int) -> None:
        if self.writer is None:
            fourcc = cv2.VideoWriter_fourcc(*("mp4v" if self.path.suffix.lower() == ".mp4" else "MJPG"))
            self.writer = cv2.VideoWriter(str(self._tmp), fourcc, self.timeline.fps, (image.shape[1], image.shape[0]))
            if not self.writer.isOpened():
                raise InputError(f"{self.path}: OpenCV cannot write this video format")
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        self.pictures += 1
        for _ in range(times):
            self.writer.write(bgr)
            self.count += 1
        disk = os.statvfs(self._tmp.parent)
        size = self._tmp.stat().st_size if self._tmp.exists() else 0
        if disk.f_bavail * disk.f_frsize < max(4 << 20, self.RESERVE_FRAMES * size / self.count):
            self._finish()
            raise OSError(errno.ENOSPC, f"the disk is nearly full; {self.path} closed after {self.count} frames")

    def _finish(self) -> None:
        """Finish the file: renamed into place when it has frames, removed when it has none."""
        if self.writer is not None:
            self.writer.release()
            self.writer = None
            if self.count:
                self._tmp.replace(self.path)
            else:
                self._tmp.unlink(missing_ok=True)

    def close(self) -> None:
        """Encode what is waiting (the held picture once, if `end` was not called), finish the file, and raise an
        error not yet raised."""
        self.end()
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        self._finish()
        self._raise()


def head_quaternion(record: dict) -> np.ndarray:
    """The tracked head's turn (x, y, z, w) in model space, relative to facing the camera (w >= 0): the turn an
    avatar's head takes."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(MODEL_TO_CAMERA.T @ np.asarray(record["pose"]["R"])).as_quat()
    return q if q[3] >= 0 else -q


def gaze_angles(direction) -> tuple[float, float]:
    """A gaze direction in the head's frame as (yaw, pitch) in radians: +yaw to the subject's left, +pitch up."""
    x, y, z = direction
    return math.atan2(x, z), math.asin(max(-1.0, min(1.0, y)))


def head_pose_unity(record: dict) -> tuple[list, list]:
    """The head's position and rotation quaternion (x, y, z, w) in Unity's frame (left-handed, y up, metres),
    as VMC expects: model space is right-handed with +z toward the camera, so z flips."""
    t = MODEL_TO_CAMERA.T @ np.asarray(record["pose"]["t"])
    qx, qy, qz, qw = head_quaternion(record)
    return [float(t[0]), float(t[1]), float(-t[2])], [float(-qx), float(-qy), float(qz), float(qw)]


def eye_rotations_unity(record: dict) -> dict:
    """Each eye bone's rotation relative to the head, `{"LeftEye": [qx, qy, qz, qw], "RightEye": ...}` in Unity's
    frame: the turn that takes the head's forward to the eye's gaze (yaw about the head's up, then pitch), so an
    eye does not roll."""
    from scipy.spatial.transform import Rotation

    out = {}
    for side, bone in (("left", "LeftEye"), ("right", "RightEye")):
        yaw, pitch = gaze_angles(record["gaze"][side])
        qx, qy, qz, qw = Rotation.from_euler("YX", [yaw, -pitch]).as_quat()
        out[bone] = [float(-qx), float(-qy), float(qz), float(qw)]
    return out


# VMC 2.5's calibration states, by the tracker's record's "calibration" (VMC: Uncalibrated 0, Calibrating 2,
# Calibrated 3; a tracker with calibration off fits the template as it is)
VMC_CALIBRATION = {"off": 0, "calibrating": 2, "calibrated": 3}


class VmcOutput(SinceStart):
    """The VMC protocol (2.7), one OSC bundle per frame, to HOST:PORT only: `/VMC/Ext/OK loaded calibration_state
    calibration_mode tracking` (loaded 1; `VMC_CALIBRATION`; mode 0, normal; tracking 1 where the face was found,
    0 where it was not, so receivers show it lost and hold the pose), `/VMC/Ext/T seconds` (the frame's capture
    time from the session's start), `/VMC/Ext/Root/Pos root` at the origin (the head moves, not the body),
    `/VMC/Ext/Blend/Val name value` for the 52 ARKit shapes, `/VMC/Ext/Blend/Apply`, and `/VMC/Ext/Bone/Pos Head
    px py pz qx qy qz qw` (with `LeftEye` and `RightEye`, rotations only, where the tracker gives gaze)."""

    def __init__(self, address: str = f"127.0.0.1:{VMC_PORT}"):
        from pythonosc.udp_client import SimpleUDPClient

        host, _, port = address.rpartition(":")
        self.label = f"VMC {address}"
        try:
            self.client = SimpleUDPClient(host or "127.0.0.1", int(port))
        except (ValueError, OSError) as exc:
            raise InputError(f"--osc {address}: expected HOST:PORT ({exc})") from None

    def write(self, item: dict) -> None:
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        record = item["record"]
        bundle = OscBundleBuilder(IMMEDIATELY)

        def message(address, *args):
            m = OscMessageBuilder(address=address)
            for a in args:
                m.add_arg(a)
            bundle.add_content(m.build())

        tracked = record["status"] == "tracked"
        message("/VMC/Ext/OK", 1, VMC_CALIBRATION[record.get("calibration", "off")], 0, int(tracked))
        message("/VMC/Ext/T", self.since_start_s(record))  # from the start: OSC's floats are 32-bit
        message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        for name, value in to_arkit(record["weights"]).items():
            message("/VMC/Ext/Blend/Val", name, float(value))
        message("/VMC/Ext/Blend/Apply")
        if tracked:
            pos, quat = head_pose_unity(record)
            message("/VMC/Ext/Bone/Pos", "Head", *[float(v) for v in pos + quat])
            if "gaze" in record:
                for bone, q in eye_rotations_unity(record).items():
                    message("/VMC/Ext/Bone/Pos", bone, 0.0, 0.0, 0.0, *q)
        self.client.send(bundle.build())

    def close(self) -> None:
        pass


def side_by_side(pictures: list, height: int = 480) -> np.ndarray:
    """Pictures scaled to one height and set side by side."""
    scaled = [p if p.shape[0] == height else cv2.resize(p, (int(round(p.shape[1] * height / p.shape[0])), height))
              for p in pictures]
    return np.concatenate(scaled, axis=1)


def annotate(image: np.ndarray, record: dict, lines: list) -> np.ndarray:
    """The camera image with the tracked landmarks, the pupils and their gaze, and a few lines of text (fps,
    latency)."""
    out = image.copy()
    if record.get("landmarks2d"):
        for p in record["landmarks2d"]:
            if p is not None and all(math.isfinite(c) for c in p):
                cv2.circle(out, (int(round(p[0])), int(round(p[1]))), 2, (60, 230, 90), -1, cv2.LINE_AA)
    if record.get("pupils2d") and record.get("gaze") and record["status"] == "tracked":
        rotation = np.asarray(record["pose"]["R"])
        for (u, v), side in zip(record["pupils2d"], ("left", "right")):
            look = rotation @ np.asarray(record["gaze"][side])  # in the camera: x right, y down, z away
            tip = (int(round(u + 40 * look[0])), int(round(v + 40 * look[1])))
            cv2.line(out, (int(round(u)), int(round(v))), tip, (255, 200, 40), 1, cv2.LINE_AA)
            cv2.circle(out, (int(round(u)), int(round(v))), 2, (255, 200, 40), -1, cv2.LINE_AA)
    for i, text in enumerate(lines):
        cv2.putText(out, text, (8, 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
