"""A tracker in processes of its own, for sessions that render while they track.

Why processes and not threads: dlib's detector and shape predictor and moderngl's calls keep Python's global
lock while they work, so in one process the tracking and the rendering take turns on one core however many
there are. Here the session's track stage hands each frame over and waits (without the lock) for the record.
Why two: the landmarks (three predictor runs and the pupils, about 11 ms here) and the fit (5-7 ms) are two
halves that need not wait for each other, so a frame's landmarks are found while the frame before is fitted;
on a slow or busy machine the tracker then keeps up with the camera where one process running both in turn
falls behind. The frame's grey image and depth (1.5 MB at 640x480) go through shared memory and only a short
message down the pipes: pickled they took 2.3-2.8 ms a frame on this machine (ad hoc, in a session), the parent
holding the lock to pickle them. The children's BLAS runs on one thread: their matrices are small (57
weights), and OpenBLAS's idle threads spin on the cores the renderer needs.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import threading
import time
from collections.abc import Iterator
from multiprocessing import shared_memory

import cv2
import numpy as np

from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.tracking.capture.frames import RGBDFrame

DETECTION_KWARGS = ("detector", "pupils", "options")  # what of a Tracker's arguments its Detection takes
# how often (frames) the landmark process sends what it has learnt of the person, which a restarted one takes up;
# and whenever its face box has learnt where a detection sits (every `TrackerOptions.confirm_every` frames)
LEARNT_EVERY = 30


def _said(exc: Exception):
    """An error for the parent to raise: bad input as itself (the CLI says it in one line), any other as text."""
    return exc if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"


def _slot(slots: dict, name: str, shape: tuple) -> "FrameSlot":
    """The parent's frame slot of that name, attached once and kept (the parent cycles through a few)."""
    if name not in slots or slots[name].shape != tuple(shape):
        if name in slots:
            slots.pop(name).close()
        slots[name] = FrameSlot(shape, name)
    return slots[name]


def _detect(conn, fit_conn, kwargs, learnt=None) -> None:
    """The landmark process: frames from the parent, what it finds in each to the fit process (and every
    `LEARNT_EVERY` frames or so what it has learnt, which the fit passes on to the parent); from the fit, the face's
    place in each fitted frame, which the next frames' boxes follow."""
    from .tracker import Detection

    try:
        detection = Detection(**kwargs)
        detection.prepare()
        if learnt is not None:
            detection.relearn(learnt)
    except Exception as exc:  # the parent raises it
        conn.send(("error", _said(exc)))
        return
    conn.send(("ready", None))
    slots, frames, sent_box = {}, 0, detection.box.detections
    while True:
        try:
            message = conn.recv()
        except EOFError:  # the parent is gone or starting new children
            break
        if message is None:
            fit_conn.send(None)
            break
        name, shape, intrinsics, timestamp_ns, index, landmarks = message
        try:
            while fit_conn.poll():  # the fits done since the last frame (the one before this, or older)
                detection.box.follow(fit_conn.recv())
            timings, found = {}, None
            if landmarks is None:
                found = detection(_slot(slots, name, shape).gray, timings, timestamp_ns)
            frames += 1
            learnt = None
            if frames % LEARNT_EVERY == 0 or detection.box.detections != sent_box:
                learnt, sent_box = detection.learnt(), detection.box.detections
            fit_conn.send(("frame", (message, found, timings, learnt)))
        except Exception as exc:  # the fit process passes it on with the frame's place in the order
            fit_conn.send(("error", _said(exc)))


def _fit(conn, detect_conn, model, kwargs, calibrated=None) -> None:
    """The fit process: each frame's landmarks from the landmark process, its depth from the frame slot, the
    record to the parent."""
    from .tracker import Tracker

    try:
        tracker = Tracker(model, **kwargs)
        if calibrated is not None:
            tracker.resume(calibrated)
    except Exception as exc:  # the parent raises it
        conn.send(("error", _said(exc)))
        return
    conn.send(("ready", None))
    model = tracker.model
    slots = {}
    while True:
        try:
            item = detect_conn.recv()
        except (EOFError, OSError):  # the landmark process died (a reset where it left bytes unread): end too,
            break                    # so that the parent starts both again
        if item is None:
            break
        kind, payload = item
        if kind == "error":
            conn.send(("error", payload))
            continue
        (name, shape, intrinsics, timestamp_ns, index, landmarks), found, timings, learnt = payload
        try:
            slot = _slot(slots, name, shape)
            gray, depth = slot.gray, slot.depth  # the parent writes this slot again only after this record
            # the colour the frame must have, as a view of the grey (no copy): the tracker reads only `gray`
            frame = RGBDFrame(np.broadcast_to(gray[..., None], gray.shape + (3,)), depth, intrinsics, timestamp_ns,
                              index)
            record = tracker.track(frame, landmarks, gray=gray, detected=None if landmarks is not None
                                   else (found, timings))
        except Exception as exc:
            conn.send(("error", _said(exc)))
            continue
        try:
            detect_conn.send(tracker.face2d)
        except OSError:  # the landmark process died with this frame in flight: as above
            break
        try:
            if tracker.model is not model:  # calibrated: the parent draws the user's model from now on,
                model = tracker.model        # and keeps the calibration for restarted children
                conn.send(("model", (tracker.calibrated, tracker.calibration_s)))
            if learnt is not None:  # with this frame's record: a restart then resends only frames after it
                conn.send(("learnt", learnt))
            conn.send(("record", record))
        except Exception as exc:
            conn.send(("error", _said(exc)))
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
    """`Tracker(model, **kwargs)` run in two child processes, one finding each frame's landmarks and pupils, the
    other fitting the model to them: with `submit` and `receive` a frame's landmarks are found while the frame
    before is fitted (a session's track stage then takes the longer of the two, not their sum, and each has a
    core). `track(frame)` is the two in one call. `model` is the one the fit uses: the template, then the
    user's once calibrated.

    The landmark process's face box follows the newest fit it has; with two frames in flight that is the
    frame before the one before, 67 ms old at 30 fps, about as far as the box moves between two
    detections' confirmations anyway.

    A child that dies (killed, crashed, out of memory) is noticed at the next record (its pipe closes): both are
    started again with the calibration made, if any, and what the landmarks had learnt of the person up to a
    second before (`Detection.learnt`), and given the frames in flight again; `restarts` counts
    them and `recoveries_s` times them. A child that dies on the same frame twice is an error of the frame's."""

    DEPTH = 2  # frames in flight

    def __init__(self, model: BlendshapeModel, **kwargs):
        self.model, self._template, self._kwargs, self._calibrated = model, model, kwargs, None
        self._learnt = None  # what the landmark process had learnt of the person, for a restarted one
        self.restarts, self.recoveries_s = 0, []
        self.calibration_s = None  # how long the user's model took to make, once made (None: colour only, or not yet)
        self._slots = [None] * self.DEPTH
        self._pending = collections.deque()  # (slot, message) of each frame in flight, oldest first
        self._lock = threading.Lock()  # `submit` and `receive` may run on two threads
        self._start()

    def _start(self) -> None:
        context = multiprocessing.get_context("spawn")  # no fork of a process holding GL contexts and threads
        self._conn, fit_end = context.Pipe()
        self._detect_conn, detect_end = context.Pipe()
        near, far = context.Pipe()  # between the two children
        kwargs = dict(self._kwargs, calibration=None) if self._calibrated is not None else self._kwargs
        detection = {k: v for k, v in self._kwargs.items() if k in DETECTION_KWARGS}
        self._process = context.Process(target=_fit, args=(fit_end, far, self._template, kwargs, self._calibrated),
                                        name="tracker fit", daemon=True)
        self._detector = context.Process(target=_detect, args=(detect_end, near, detection, self._learnt),
                                         name="tracker landmarks", daemon=True)
        unset = "OPENBLAS_NUM_THREADS" not in os.environ  # a user's setting wins
        if unset:
            os.environ["OPENBLAS_NUM_THREADS"] = "1"  # a child reads its environment when it starts
        try:
            self._process.start()
            self._detector.start()
        finally:
            if unset:
                del os.environ["OPENBLAS_NUM_THREADS"]
        for end in (fit_end, detect_end, near, far):  # the children's now: a dead child's pipes then close
            end.close()
        self._receive(self._detect_conn)
        self._receive(self._conn)

    def _receive(self, conn):
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                raise ChildDied(self._process.exitcode) from None
            if kind == "error":
                if isinstance(payload, InputError):
                    raise InputError(str(payload))
                raise RuntimeError(f"in the tracker process: {payload}")
            if kind == "learnt":
                self._learnt = payload
            elif kind == "model":
                self._calibrated, self.calibration_s = payload
                self.model = self._calibrated[0]
            else:
                return payload

    def submit(self, frame: RGBDFrame, landmarks=None) -> None:
        """Hand a frame over; at most `DEPTH` may be in flight (a `receive` makes room)."""
        with self._lock:
            if len(self._pending) >= self.DEPTH:
                raise RuntimeError(f"{self.DEPTH} frames are in flight already: receive one first")
            used = {i for i, _ in self._pending}
            i = next(k for k in range(self.DEPTH) if k not in used)
            shape = frame.depth.shape
            if self._slots[i] is None or self._slots[i].shape != shape:
                if self._slots[i] is not None:
                    self._slots[i].close(unlink=True)
                self._slots[i] = FrameSlot(shape)
            slot = self._slots[i]
            cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY, dst=slot.gray)
            np.copyto(slot.depth, frame.depth)
            message = (slot.name, shape, frame.intrinsics, frame.timestamp_ns, frame.index, landmarks)
            self._pending.append((i, message))
            try:
                self._detect_conn.send(message)
            except (BrokenPipeError, ConnectionResetError, OSError):
                pass  # a child died: `receive` finds out, starts both again and sends this frame again

    def receive(self) -> dict:
        """The record of the oldest frame in flight."""
        for attempt in range(2):
            conn = self._conn
            try:
                record = self._receive(conn)
            except ChildDied:
                with self._lock:
                    if attempt:
                        raise RuntimeError(f"the tracker process died twice on frame {self._pending[0][1][4]}") \
                            from None
                    self._restart()
                continue
            except (RuntimeError, InputError):
                with self._lock:
                    self._pending.popleft()  # that frame's answer was the error
                raise
            with self._lock:
                self._pending.popleft()
            return record

    def _restart(self) -> None:
        t = time.perf_counter()
        self._stop_children()
        self._start()
        for _, message in self._pending:
            self._detect_conn.send(message)
        self.restarts += 1
        self.recoveries_s.append(time.perf_counter() - t)

    def track(self, frame: RGBDFrame, landmarks=None) -> dict:
        self.submit(frame, landmarks)
        return self.receive()

    def track_all(self, frames) -> Iterator[dict]:
        """Each frame's record, in order, `DEPTH` frames in flight: a recording tracked as fast as the slower of
        the two halves, the next frame read (decoded) meanwhile."""
        in_flight = 0
        for frame in frames:
            if in_flight == self.DEPTH:
                yield self.receive()
                in_flight -= 1
            self.submit(frame)
            in_flight += 1
        for _ in range(in_flight):
            yield self.receive()

    def _stop_children(self, ask: bool = False) -> None:
        if ask:
            try:
                self._detect_conn.send(None)  # the landmark process passes it on to the fit
            except (BrokenPipeError, OSError):
                pass
        self._detect_conn.close()  # ends a landmark process waiting for a frame
        for process in (self._detector, self._process):
            process.join(timeout=5 if ask else 1)
            if process.is_alive():
                process.terminate()
                process.join(timeout=1)
        self._conn.close()

    def close(self) -> None:
        self._stop_children(ask=True)
        for i, slot in enumerate(self._slots):
            if slot is not None:
                slot.close(unlink=True)
                self._slots[i] = None


class ChildDied(RuntimeError):
    def __init__(self, exitcode):
        super().__init__(f"the tracker process ended (exit code {exitcode})")
