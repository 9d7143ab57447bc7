"""Live and replay sessions: capture -> track -> render -> outputs, concurrently.

Capture and tracking run on their own threads (a tracker in processes of its own, two frames in flight: one
thread hands frames over, another takes the records back); rendering and the outputs on the calling thread (it
owns the GL context), a video's encoding on the output's own thread (its time is the "encode" stage). Queues
between stages hold one item: a stage that falls behind finds only the newest frame and the stale ones are
dropped and counted, so latency does not build up. With `every_frame` the queues block instead
(offline renders of a recording). Ctrl-C ends the session cleanly: sources closed, files flushed.

The outputs keep the source's time, not the session's pace (see `outputs`): a video of a session that dropped
half its frames lasts as long as the session, each dropped frame showing the picture before it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import cv2
import moderngl
import numpy as np

from rgbd_retarget.keyshapes.arkit import ARKIT_52, ict_name, to_arkit
from rgbd_retarget.render.camera import MODEL_TO_CAMERA, Intrinsics, front_rotation, look_at_model
from rgbd_retarget.tracking.presence import Presence

from .outputs import annotate, side_by_side

_END = object()


@dataclass
class Stats:
    """A session's counts and timings. Its rates are per second of the source's time (the camera's clock, a
    recording's timestamps), so no rate exceeds the source's: a replay that runs faster than real time says so
    as `speed` instead."""

    fps: float = 30.0  # the source's rate
    frames_in: int = 0
    tracked: int = 0
    dropped: int = 0
    out: int = 0  # frames whose pictures reached the outputs
    repeated: int | None = None  # frames of the video that show the picture before again (None: no video)
    damaged: dict = field(default_factory=dict)  # frames the source skipped: {index: reason}
    failed_outputs: dict = field(default_factory=dict)  # outputs stopped on an error: {label: reason}
    restarts: int = 0  # tracker processes that died and were started again
    reconnects: int = 0  # times a camera that went away was opened again
    contexts: int = 0  # GL contexts lost and made anew
    stages: dict = field(default_factory=lambda: {"track": [], "render": [], "output": []})
    latency: list = field(default_factory=list)
    tracker_ms: dict = field(default_factory=dict)  # the tracker's own timings (detect, landmarks, fit, ...)
    first_ns: int | None = None  # capture times (the source's clock) of the first and newest frames
    last_ns: int | None = None
    started: float | None = None  # wall clock (perf_counter) at the first frame, and at the newest out
    last_out: float | None = None
    recent: deque = field(default_factory=lambda: deque(maxlen=256))  # capture times of the frames out lately
    outputs: dict = field(default_factory=dict)  # what outputs say of themselves (a page's viewers, drops)
    depth: bool = False  # some frame so far had depth: False is a colour-only session (a webcam, a video)

    def note_in(self, timestamp_ns: int, frame=None) -> None:
        """A frame came in; `frame` (an `RGBDFrame`) is looked at for depth until one has it."""
        self.depth = self.depth or (frame is not None and frame.has_depth)
        self.frames_in += 1
        if self.first_ns is None:
            self.first_ns, self.started = timestamp_ns, time.perf_counter()
        self.last_ns = timestamp_ns

    def note_out(self, timestamp_ns: int, now: float) -> None:
        self.out += 1
        self.last_out = now
        self.recent.append(timestamp_ns)

    def source_s(self) -> float:
        """How long the source ran: its first to its newest frame, and that frame's own time."""
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) * 1e-9 + 1.0 / self.fps

    def speed(self) -> float:
        """The source's seconds a second of the wall clock: 1 for a camera or a paced replay, more for an offline
        render that runs ahead."""
        wall = (self.last_out or 0.0) - (self.started or 0.0)
        return self.source_s() / wall if self.out and wall > 0 else 0.0

    def shown_recently(self) -> float:
        """Frames out a second over the last second of the source's time (or less, at the start)."""
        if not self.recent:
            return 0.0
        newest = self.recent[-1]
        window = min(1.0, (newest - self.first_ns) * 1e-9 + 1.0 / self.fps)
        return sum(t > newest - window * 1e9 for t in self.recent) / window

    def summary(self) -> dict:
        def stat(values):
            v = np.asarray(values[-1000:]) if values else np.zeros(1)
            return {"median_ms": round(float(np.median(v)) * 1000, 2), "p95_ms": round(float(np.quantile(v, 0.95)) * 1000, 2)}

        seconds = self.source_s()
        per_s = (lambda n: round(n / seconds, 2)) if seconds else (lambda n: 0.0)
        return {"frames_in": self.frames_in, "tracked": self.tracked, "dropped": self.dropped, "out": self.out,
                "repeated": self.repeated, "source_s": round(seconds, 3), "fps_source": round(self.fps, 2),
                "tracked_per_s": per_s(self.tracked), "shown_per_s": per_s(self.out),
                "speed": round(self.speed(), 3),
                "damaged": len(self.damaged), "damaged_frames": {str(i): r for i, r in sorted(self.damaged.items())},
                "failed_outputs": dict(self.failed_outputs), "restarts": self.restarts,
                "reconnects": self.reconnects, "contexts": self.contexts,
                "stages": {k: stat(v) for k, v in self.stages.items()}, "latency": stat(self.latency),
                "tracker_ms": {k: round(float(np.median(v[-1000:])), 2) for k, v in self.tracker_ms.items()},
                "outputs": dict(self.outputs), "depth": self.depth}

    def overlay(self) -> str:
        """The per-frame caption: frames shown a second lately, of the source's, and the recent latency (cheap:
        no full summary each frame)."""
        recent = self.latency[-30:]
        latency = 1000 * float(np.median(recent)) if recent else 0.0
        return (f"{self.shown_recently():.1f} of {self.fps:.0f} fps  latency {latency:.0f} ms"
                + ("" if self.depth else "  colour only"))

    def line(self) -> str:
        s = self.summary()
        stages = ", ".join(f"{k} {v['median_ms']:.1f}/{v['p95_ms']:.1f}" for k, v in s["stages"].items())
        return (f"{'' if self.depth else 'colour only  '}"
                f"in {s['frames_in']} ({s['source_s']:.2f} s at {s['fps_source']:g} fps)  tracked {s['tracked']} "
                f"({s['tracked_per_s']:.1f}/s)  shown {s['out']} ({s['shown_per_s']:.1f}/s)  dropped {s['dropped']}  "
                f"{'' if self.repeated is None else f'repeated {self.repeated}  '}damaged {s['damaged']}  "
                f"{f'restarts {self.restarts}  ' if self.restarts else ''}"
                f"{f'reconnects {self.reconnects}  ' if self.reconnects else ''}"
                f"{f'new GL contexts {self.contexts}  ' if self.contexts else ''}"
                f"latency {s['latency']['median_ms']:.1f}/{s['latency']['p95_ms']:.1f} ms  "
                f"{s['speed']:.2f}x real time  stages median/p95 ms: {stages}"
                + "".join(f"  {label}: " + ", ".join(f"{k} {v}" for k, v in said.items())
                          for label, said in self.outputs.items()))


ARKIT_ONLY = {n for n in ARKIT_52 if ict_name(n) != n}  # the names only an ARKit-named rig has


def _moving(model) -> np.ndarray:
    """The vertices some key shape moves (by more than 1 % of the largest motion: still parts do not count), or all
    of them if none does."""
    if model.n_shapes == 0:
        return model.neutral
    reach = np.abs(model.deltas).max(axis=(0, 2))
    moved = reach > 0.01 * reach.max()
    return model.neutral[moved] if moved.sum() >= 3 else model.neutral


class Views:
    """The session's pictures: the camera image with landmarks, the source model's fit over it, the avatar."""

    def __init__(self, ctx, source_model, avatar, intrinsics: Intrinsics, size: int = 480, lod: str = "auto"):
        """`lod`: the meshes drawn ("auto": lighter ones on a CPU rasteriser; see `render.lod`)."""
        from rgbd_retarget.render.lod import choose, drawn, level_of_detail
        from rgbd_retarget.render.renderer import Renderer

        self.ctx, self.intrinsics, self.size, self.lod = ctx, intrinsics, size, lod
        self.detail = choose(lod, ctx.info.get("GL_RENDERER", ""))
        self.source_model = self.fit_renderer = self._fit_lod = None
        self.follow(source_model)
        k = Intrinsics.from_fov(size, size, 30.0)
        self.front = front_rotation(avatar)
        mesh = drawn(level_of_detail(avatar, self.detail, self.front), avatar)
        self.avatar_renderer = Renderer(ctx, mesh.model, k, normals=mesh.normals)
        head = _moving(avatar)  # a whole body, a room: the camera frames and turns the head, what the shapes move
        self.r0, self.t0 = look_at_model(head, k, self.front, margin=1.3)
        self.centre = head.mean(axis=0)
        self.avatar = avatar
        self.avatar_names = set(avatar.names)
        # an avatar with ARKit's names (--names arkit, a VRM's perfect sync) gets the weights under those too
        self.arkit = bool(self.avatar_names & ARKIT_ONLY)

    def rebuilt(self, ctx) -> "Views":
        """The same views in a new GL context (after the old one was lost)."""
        return Views(ctx, self.source_model, self.avatar, self.intrinsics, self.size, self.lod)

    def follow(self, source_model) -> None:
        """Draw the fit with `source_model` from now on (the tracker's model: the user's once calibrated)."""
        if source_model is self.source_model:
            return
        from rgbd_retarget.render.lod import drawn, level_of_detail
        from rgbd_retarget.render.renderer import Renderer

        # the fit is drawn as its skin only: the overlay needs the face, not the teeth and eyelashes behind it
        # (and only the skin's vertices are blended each frame: 11k of ICT's 27k)
        skin, _ = source_model.restricted(source_model.surface_faces())
        if self.fit_renderer is not None:
            self.fit_renderer.release()
        # the calibrated model has the template's topology: its lighter mesh is carried, not made again
        if self._fit_lod is None or not self._fit_lod.fits(skin):
            self._fit_lod = level_of_detail(skin, self.detail, np.eye(3))  # ICT's skin faces +z
        mesh = drawn(self._fit_lod, skin)
        self.fit_renderer = Renderer(self.ctx, mesh.model, self.intrinsics, background=(0.0, 0.0, 0.0),
                                     normals=mesh.normals)
        self.source_model = source_model

    def avatar_pose(self, record: dict):
        """The avatar turned as the tracked head is turned, about its own centre, framed as at rest."""
        if record["status"] != "tracked":
            return self.r0, self.t0
        head = MODEL_TO_CAMERA.T @ np.asarray(record["pose"]["R"])
        r = MODEL_TO_CAMERA @ head @ self.front
        return r, self.t0 + self.r0 @ self.centre - r @ self.centre

    def make(self, frame, record: dict, lines: list, wanted=None) -> dict:
        """The pictures named in `wanted` ("camera", "fit", "avatar", "side_by_side"; None: all) and the record.
        Only what they need is drawn: an avatar video alone skips the fit's render and the composite."""
        wanted = {"side_by_side"} if wanted is None else set(wanted)
        if "side_by_side" in wanted:
            wanted |= {"camera", "fit", "avatar"}
        tracked = record["status"] == "tracked"
        # both draws are issued before either is read back, so llvmpipe rasterises the first while the second's
        # vertices are processed
        if tracked and "fit" in wanted:
            self.fit_renderer.draw(record["weights"], np.asarray(record["pose"]["R"]), record["pose"]["t"])
        if "avatar" in wanted:
            named = {**to_arkit(record["weights"]), **record["weights"]} if self.arkit else record["weights"]
            weights = {n: v for n, v in named.items() if n in self.avatar_names}
            self.avatar_renderer.draw(weights, *self.avatar_pose(record))
        pictures = {"record": record}
        if "camera" in wanted:
            pictures["camera"] = annotate(frame.color, record, lines)
        if "fit" in wanted:
            fit = frame.color >> 1
            if tracked:
                drawn_rgb = self.fit_renderer.read_color()
                # lit skin is never black, the background is: its grey is the mask (no depth read needed), and
                # OpenCV copies under it in a tenth of a millisecond where numpy's masked copy took six (ad hoc)
                drawn = cv2.cvtColor(drawn_rgb, cv2.COLOR_RGB2GRAY)
                cv2.copyTo(cv2.addWeighted(frame.color, 0.35, drawn_rgb, 0.65, 0.0), drawn, fit)
            pictures["fit"] = fit
        if "avatar" in wanted:
            pictures["avatar"] = self.avatar_renderer.read_color()
        if "side_by_side" in wanted:
            pictures["side_by_side"] = side_by_side([pictures[k] for k in ("camera", "fit", "avatar")],
                                                    frame.color.shape[0])
        return pictures


class Session:
    """One run of a source through the tracker into outputs. `run()` returns the final `Stats`."""

    def __init__(self, source, tracker, outputs: list, views: Views | None = None, every_frame: bool = False,
                 report=print, report_every_s: float = 1.0, max_frames: int | None = None, new_context=None):
        self.source, self.tracker, self.outputs, self.views = source, tracker, outputs, views
        self._all_outputs = list(outputs)  # `outputs` loses those that fail
        self.new_context = new_context  # makes a GL context when the views' one is lost (headless sessions)
        self.every_frame, self.report, self.report_every_s = every_frame, report, report_every_s
        self.max_frames = max_frames
        self.stats = Stats(fps=float(getattr(source, "fps", None) or 30.0))
        self.presence = Presence()  # says when the face goes and comes back; its gaps end the session's lines
        # the pictures the outputs show (a network output needs none)
        self.wanted = {o.picture for o in outputs if getattr(o, "picture", None)}
        self.stop = threading.Event()
        self.errors = []

    def _put(self, q: queue.Queue, item) -> None:
        if self.every_frame or item is _END:
            while not self.stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    return
                except queue.Full:
                    continue
            return
        try:
            q.put_nowait(item)
        except queue.Full:
            try:
                q.get_nowait()  # the newest frame wins
                self.stats.dropped += 1
            except queue.Empty:
                pass
            q.put_nowait(item)

    def _capture(self, out: queue.Queue) -> None:
        self.stats.damaged = getattr(self.source, "damaged", {})  # the source's own tally, kept up to date by it
        try:
            for frame in self.source:
                if self.stop.is_set():
                    break
                self.stats.reconnects = getattr(self.source, "reconnects", 0)
                self.stats.note_in(frame.timestamp_ns, frame)
                self._put(out, (frame, time.perf_counter()))
                if self.max_frames is not None and self.stats.frames_in >= self.max_frames:
                    break
        except Exception as exc:  # reported by the main thread, which then ends the session
            self.errors.append(exc)
        finally:
            self._put(out, _END)

    def _track(self, inp: queue.Queue, out: queue.Queue) -> None:
        if hasattr(self.tracker, "submit"):
            return self._track_in_flight(inp, out)
        try:
            while True:
                item = inp.get()
                if item is _END or self.stop.is_set():
                    break
                frame, captured = item
                t = time.perf_counter()
                record = self.tracker.track(frame)
                self._tracked(frame, record, captured, t, out)
        except Exception as exc:
            self.errors.append(exc)
        finally:
            self._put(out, _END)

    def _track_in_flight(self, inp: queue.Queue, out: queue.Queue) -> None:
        """For a tracker that works on several frames at once (`TrackerProcess`: one frame's landmarks found
        while the one before is fitted): this thread hands frames over while there is room, taking the newest
        frame when room opens, and a second takes the records back in order."""
        room, sent = threading.Semaphore(self.tracker.DEPTH), queue.Queue()

        def receive():
            try:
                while (item := sent.get()) is not _END:
                    frame, captured, t = item
                    record = self.tracker.receive()
                    room.release()
                    self._tracked(frame, record, captured, t, out)
            except Exception as exc:
                self.errors.append(exc)
                self.stop.set()
            finally:
                self._put(out, _END)

        receiver = threading.Thread(target=receive, daemon=True)
        receiver.start()
        try:
            while not self.stop.is_set():
                if not room.acquire(timeout=0.1):
                    continue
                try:
                    item = inp.get(timeout=0.1)  # not forever: a stopped session's capture may send no end
                except queue.Empty:
                    room.release()
                    continue
                if item is _END or self.stop.is_set():
                    break
                frame, captured = item
                t = time.perf_counter()
                self.tracker.submit(frame)
                sent.put((frame, captured, t))
        except Exception as exc:
            self.errors.append(exc)
        finally:
            sent.put(_END)
            receiver.join()

    def _tracked(self, frame, record: dict, captured: float, started: float, out: queue.Queue) -> None:
        """Count a frame's record (its track stage from hand-over to record) and pass it to the renderer."""
        self.stats.stages["track"].append(time.perf_counter() - started)
        for part, ms in record.get("timings_ms", {}).items():  # where the tracker's own time went
            self.stats.tracker_ms.setdefault(part, []).append(ms)
        self.stats.tracked += record["status"] == "tracked"
        said = self.presence.note(record)
        if said and self.report:
            self.report(said)
        self.stats.restarts = getattr(self.tracker, "restarts", 0)
        self._put(out, (frame, record, captured))

    def _pictures(self, frame, record: dict, lines: list) -> dict:
        """The outputs' pictures; a lost GL context (a driver reset) is made anew once a frame, if it can be."""
        if not (self.views and self.wanted):
            return {"record": record}
        try:
            return self.views.make(frame, record, lines, self.wanted)
        except moderngl.Error as exc:
            if self.new_context is None:
                raise
            self.views = self.views.rebuilt(self.new_context())
            self.stats.contexts += 1
            if self.report:
                self.report(f"the GL context was lost ({exc}); drawing in a new one")
            return self.views.make(frame, record, lines, self.wanted)

    def _drop(self, output, exc: OSError) -> None:
        """Stop one output that failed, say so in one line, and keep the others going."""
        label = str(getattr(output, "label", output.__class__.__name__))
        reason = f"{exc.__class__.__name__}: {exc.strerror or exc}"
        self.stats.failed_outputs[label] = reason
        if output in self.outputs:
            self.outputs.remove(output)
        try:
            output.close()
        except OSError:
            pass
        if self.report:
            self.report(f"output {label} stopped ({reason}); {len(self.outputs)} other output(s) go on")

    def _call(self, method: str, *args) -> None:
        """`begin` or `end` on the outputs that keep time; one that fails is stopped alone, as on `write`."""
        for output in list(self.outputs):
            if hasattr(output, method):
                try:
                    getattr(output, method)(*args)
                except OSError as exc:
                    self._drop(output, exc)

    def run(self) -> Stats:
        frames, records = queue.Queue(maxsize=1), queue.Queue(maxsize=1)
        threads = [threading.Thread(target=self._capture, args=(frames,), daemon=True),
                   threading.Thread(target=self._track, args=(frames, records), daemon=True)]
        for th in threads:
            th.start()
        last_report = time.perf_counter()
        try:
            while True:
                try:
                    item = records.get(timeout=0.2)
                except queue.Empty:
                    if self.errors:
                        break
                    continue
                if item is _END:
                    break
                frame, record, captured = item
                t = time.perf_counter()
                if self.views is not None and getattr(self.tracker, "model", None) is not None:
                    self.views.follow(self.tracker.model)
                lines = [self.stats.overlay(), record["status"]]
                pictures = self._pictures(frame, record, lines)
                pictures["captured"] = captured  # when the frame was taken (perf_counter), for outputs' latency
                self.stats.stages["render"].append(time.perf_counter() - t)
                t = time.perf_counter()
                if not self.stats.out:
                    self._call("begin", self.stats.first_ns, self.stats.fps)
                for output in list(self.outputs):
                    try:
                        output.write(pictures)
                    except OSError as exc:  # a full disk, a vanished folder, an unreachable host: that output only
                        self._drop(output, exc)
                if not self.outputs:
                    break
                now = time.perf_counter()
                self.stats.stages["output"].append(now - t)
                self.stats.latency.append(now - captured)
                self.stats.note_out(frame.timestamp_ns, now)
                if self.report and now - last_report >= self.report_every_s:
                    self.report(self.stats.line())
                    last_report = now
        except KeyboardInterrupt:
            pass
        finally:
            self.stop.set()
            threads[0].join(timeout=2)  # a live camera may be blocked on the device: close it after a moment
            self.source.close()
            for th in threads:
                th.join(timeout=5)
            # the outputs last as long as the source did: to its newest frame, dropped or not, except offline,
            # where frames not yet worked on when the session stopped are not part of it
            self._call("end", None if self.every_frame else self.stats.last_ns)
            for output in list(self.outputs):
                try:
                    output.close()
                except OSError as exc:
                    self._drop(output, exc)
        repeats = [o.repeated for o in self._all_outputs if hasattr(o, "repeated")]
        self.stats.repeated = max(repeats) if repeats else None
        self.stats.outputs = {o.label: o.summary() for o in self._all_outputs if hasattr(o, "summary")}
        for output in self._all_outputs:  # outputs that work on a thread of their own (video encoders)
            if getattr(output, "busy_s", None):
                self.stats.stages.setdefault("encode", []).extend(output.busy_s)
        if self.errors:
            raise self.errors[0]
        return self.stats
