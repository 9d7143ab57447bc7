"""A tracker in its own process, for sessions that render while they track.

Why a process and not a thread: dlib's detector and shape predictor and moderngl's calls keep Python's global
lock while they work, so in one process the tracking and the rendering take turns on one core however many
there are. Here the session's track stage hands each frame to the child and waits (without the lock) for the
record, while the child tracks on the other core. The frame's grey image and depth (1.5 MB at 640x480) go
through shared memory and only a short message down the pipe: pickled down it they took 2.3-2.8 ms a frame on
this machine (ad hoc, in a session), the parent holding the lock to pickle them. The child's BLAS runs on one
thread: its matrices are small (57 weights), and OpenBLAS's idle threads spin on the cores the renderer needs.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from multiprocessing import shared_memory

import cv2
import numpy as np

from keyshapes.model import BlendshapeModel

from .frames import RGBDFrame


def _serve(conn, model, kwargs, calibrated=None) -> None:
    from .tracker import Tracker

    try:
        tracker = Tracker(model, **kwargs)
        if calibrated is not None:
            tracker.resume(calibrated)
        tracker.prepare()
    except Exception as exc:  # the parent raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    model = tracker.model
    slot = None
    while True:
        message = conn.recv()
        if message is None:
            break
        name, shape, intrinsics, timestamp_ns, index, landmarks = message
        try:
            if slot is None or slot.name != name:  # the first frame, or frames of another size
                if slot is not None:
                    slot.close()
                slot = FrameSlot(shape, name)
            gray, depth = slot.gray, slot.depth  # the parent writes the slot again only after this record
            # the colour the frame must have, as a view of the grey (no copy): the tracker reads only `gray`
            frame = RGBDFrame(np.broadcast_to(gray[..., None], gray.shape + (3,)), depth, intrinsics, timestamp_ns,
                              index)
            record = tracker.track(frame, landmarks, gray=gray)
            if tracker.model is not model:  # calibrated: the parent draws the user's model from now on,
                model = tracker.model        # and keeps the calibration for a restarted child
                conn.send(("model", tracker.calibrated))
            conn.send(("record", record))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    conn.close()


class FrameSlot:
    """One frame's grey image `(H,W)` uint8 and depth `(H,W)` float32 in shared memory, made by the parent
    (`FrameSlot(shape)`, which also unlinks it) and attached by the child by name (`FrameSlot(shape, name)`;
    Python 3.11 registers an attached block with the resource tracker too, but a spawned child shares its
    parent's tracker, so that is the parent's own registration, which its unlink removes)."""

    def __init__(self, shape: tuple, name: str | None = None):
        self.shape = tuple(shape)
        n = self.shape[0] * self.shape[1]
        depth_at = -(-n // 64) * 64  # the depth's float32s aligned after the grey bytes
        self.memory = shared_memory.SharedMemory(name=name, create=name is None,
                                                 size=depth_at + 4 * n if name is None else 0)
        self.name = self.memory.name
        self.gray = np.ndarray(self.shape, np.uint8, self.memory.buf)
        self.depth = np.ndarray(self.shape, np.float32, self.memory.buf, offset=depth_at)

    def close(self, unlink: bool = False) -> None:
        del self.gray, self.depth  # views of the buffer, which cannot close while they exist
        self.memory.close()
        if unlink:
            self.memory.unlink()


class TrackerProcess:
    """`Tracker(model, **kwargs)` run in a child process; `track(frame)` returns its record, `close()` ends it.
    `model` is the one the child tracks with: the template, then the user's once calibrated.

    A child that dies (killed, crashed, out of memory) is noticed on the frame it was given (its pipe closes),
    started again with the calibration it had made, if any, and given that frame again; `restarts` counts them
    and `recoveries_s` times them. A child that dies on the same frame twice is an error of the frame's."""

    def __init__(self, model: BlendshapeModel, **kwargs):
        self.model, self._template, self._kwargs, self._calibrated = model, model, kwargs, None
        self.restarts, self.recoveries_s = 0, []
        self._slot = None
        self._start()

    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")  # no fork of a process holding GL contexts and threads
        self._conn, child = context.Pipe()
        kwargs = dict(self._kwargs, calibration=None) if self._calibrated is not None else self._kwargs
        self._process = context.Process(target=_serve, args=(child, self._template, kwargs, self._calibrated),
                                        name="tracker", daemon=True)
        unset = "OPENBLAS_NUM_THREADS" not in os.environ  # a user's setting wins
        if unset:
            os.environ["OPENBLAS_NUM_THREADS"] = "1"  # the child reads its environment when it starts
        try:
            self._process.start()
        finally:
            if unset:
                del os.environ["OPENBLAS_NUM_THREADS"]
        child.close()
        self._receive()

    def _receive(self):
        while True:
            try:
                kind, payload = self._conn.recv()
            except EOFError:
                raise ChildDied(self._process.exitcode) from None
            if kind == "error":
                raise RuntimeError(f"in the tracker process: {payload}")
            if kind != "model":
                return payload
            self._calibrated = payload
            self.model = payload[0]

    def track(self, frame: RGBDFrame, landmarks=None) -> dict:
        shape = frame.depth.shape
        if self._slot is None or self._slot.shape != shape:
            if self._slot is not None:
                self._slot.close(unlink=True)
            self._slot = FrameSlot(shape)
        cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY, dst=self._slot.gray)
        np.copyto(self._slot.depth, frame.depth)
        for attempt in range(2):
            try:
                self._conn.send((self._slot.name, shape, frame.intrinsics, frame.timestamp_ns, frame.index,
                                 landmarks))
                return self._receive()
            except (ChildDied, BrokenPipeError, ConnectionResetError):
                if attempt:
                    raise RuntimeError(f"the tracker process died twice on frame {frame.index}") from None
                t = time.perf_counter()
                self._conn.close()
                self._process.join(timeout=1)
                self._start()
                self.restarts += 1
                self.recoveries_s.append(time.perf_counter() - t)

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.terminate()
        self._conn.close()
        if self._slot is not None:
            self._slot.close(unlink=True)
            self._slot = None


class ChildDied(RuntimeError):
    def __init__(self, exitcode):
        super().__init__(f"the tracker process ended (exit code {exitcode})")
