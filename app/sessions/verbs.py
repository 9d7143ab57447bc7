"""The handlers of the verbs on sessions: track, replay, live, demo."""

from __future__ import annotations

import json

import numpy as np

from rgbd_retarget.app import data
from rgbd_retarget.keyshapes.errors import InputError


def _calibration(args):
    from rgbd_retarget.tracking.calibration import CalibrationOptions

    if args.calibrate_seconds <= 0:
        raise InputError(f"--calibrate-seconds {args.calibrate_seconds}: give a positive number of seconds")
    return CalibrationOptions(seconds=args.calibrate_seconds) if args.calibrate else None


def _tracker_options(args) -> dict:
    """The Tracker's calibration, landmark source and pupil finder as the flags give them (as specs: they may
    go to a tracker process)."""
    pupils = data.gaze_model() if args.pupils == "net" else {"disc": "disc", "off": None}[args.pupils]
    detector = data.face_landmarker_model() if args.landmarks == "mediapipe" else "dlib"
    from rgbd_retarget.tracking.calibration import checked_ipd

    return {"calibration": _calibration(args), "pupils": pupils, "detector": detector,
            "ipd_m": None if args.ipd is None else checked_ipd(args.ipd / 1000)}


# a recording this long or longer is tracked in two processes (`TrackerProcess`): a frame's landmarks found while
# the one before is fitted. They start up to a second later than one process and take the first frames slower,
# which the frames win back from about 130 on (`benchmarks/bench_track.py`, the commands' wall times: a 75-frame
# clip 4.0 s in one process against 4.8 s in two, a 354-frame one 12.9 s against 9.9 s)
PROCESSES_FROM = 150


def cmd_track(args) -> int:
    import os
    import time

    from rgbd_retarget.app.progress import Progress
    from rgbd_retarget.app.sources import load_source
    from rgbd_retarget.keyshapes.atomic import atomic_path
    from rgbd_retarget.tracking.capture.sources import open_recording
    from rgbd_retarget.tracking.presence import Presence
    from rgbd_retarget.tracking.process import TrackerProcess
    from rgbd_retarget.tracking.tracker import Tracker

    recording = open_recording(args.recording, strict=args.strict, fov=args.fov)
    started = time.perf_counter()
    two = (args.processes == "2" or args.processes == "auto" and len(recording) >= PROCESSES_FROM
           and (os.cpu_count() or 1) >= 2)
    tracker = (TrackerProcess if two else Tracker)(load_source(args.source), **_tracker_options(args))
    if not two:
        tracker.prepare()  # the landmark model loaded now, counted in the start (a TrackerProcess has loaded it)
    ready = time.perf_counter()
    bar = Progress()
    tracked = seen = 0
    frame_ms, presence = [], Presence()
    try:
        with atomic_path(args.output) as tmp, open(tmp, "w") as out:
            for record in tracker.track_all(recording):
                tracked += record["status"] == "tracked"
                presence.note(record)
                seen += 1
                frame_ms.append(record["timings_ms"].get("total", 0.0))
                out.write(json.dumps(record) + "\n")
                bar("track", record["frame"] + 1, max(len(recording), record["frame"] + 1))
    finally:
        if two:
            tracker.close()
    seconds = time.perf_counter() - ready
    bar.done()
    recording.close()
    print(f"{args.output}: {tracked} of {seen} frames tracked, {1000 * seconds / max(seen, 1):.1f} ms a frame "
          f"({ready - started:.1f} s to start, {seconds:.1f} s tracking; the tracker's work a frame: median "
          f"{np.median(frame_ms or [0.0]):.1f} ms{', landmarks and fit on two cores' if two else ''})")
    if gaps := presence.summary():
        print(gaps)
    _say_damaged(getattr(recording, "damaged", {}))
    if tracker.calibration_s is not None:
        print(f"calibrated to the face in the first {args.calibrate_seconds:g} s ({tracker.calibration_s:.1f} s)")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.output, args.frames)
    return 0


def cmd_session(args) -> int:
    from rgbd_retarget.app.sources import load_source
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.tracking.capture.sources import open_camera, open_replay
    from rgbd_retarget.tracking.process import TrackerProcess

    from .outputs import FramesOutput, VideoOutput, VmcOutput
    from .session import Session, Views

    if not (args.video or args.avatar_video or args.frames_dir or args.osc or args.window or args.serve):
        raise InputError("no output: add --window, --video FILE, --avatar-video FILE, --frames DIR, --osc [HOST:PORT] "
                         "or --serve [HOST:PORT]")
    rig = load_model(args.rig)
    source_model = load_source(args.source)
    # the source first: a recording refused at the door leaves no empty output behind
    if getattr(args, "recording", None) is not None:
        frames = open_replay(args.recording, args.every_frame, args.speed, args.strict, args.fov)
        every = args.every_frame
    else:
        frames = open_camera(args.camera)
        every = False
        if args.record:
            frames = _recording_tee(frames, args.record)
    outputs = []
    if args.video:
        outputs.append(VideoOutput(args.video))
    if args.avatar_video:
        outputs.append(VideoOutput(args.avatar_video, picture="avatar"))
    if args.frames_dir:
        outputs.append(FramesOutput(args.frames_dir))
    if args.osc:
        outputs.append(VmcOutput(args.osc))
    page = None
    if args.serve:
        from .live import LiveOutput, LiveServer

        page = LiveServer(args.rig, args.serve)
        outputs.append(LiveOutput(page))
        print(f"the avatar live: {page.url} (for OBS, a Browser source with {page.url}?overlay)", flush=True)
    ctx = None
    if args.window:
        from .window import WindowOutput

        k = frames.intrinsics
        window = WindowOutput(k.width * 3, k.height, title=f"retarget: {args.rig.name}")
        outputs.append(window)
        ctx = window.ctx  # one context: the views draw offscreen in the window's own
    needs_pictures = any(getattr(o, "picture", None) for o in outputs)  # VMC and the page draw nothing here
    views = Views(ctx or headless_context(), source_model, rig, frames.intrinsics, lod=args.lod) \
        if needs_pictures else None
    # a live session keeps tracking with the template while the user's model is made; an offline render waits
    tracker = TrackerProcess(source_model, background=not every, **_tracker_options(args))
    session = Session(frames, tracker, outputs, views, every_frame=every,
                      new_context=None if ctx else headless_context)
    try:
        stats = session.run()
    finally:
        tracker.close()
        if page is not None:
            page.close()
    summary = stats.summary()
    print(f"done: {stats.line()}")
    if gaps := session.presence.summary():
        print(gaps)
    for video in (o for o in outputs if isinstance(o, VideoOutput) and o.count):
        print(f"{video.path}: {video.timeline.seconds(video.count):.2f} s, {video.count} frames at "
              f"{video.timeline.fps:g} fps ({video.pictures} pictures, {video.repeated} repeated where frames were "
              "dropped)")
    _say_damaged(stats.damaged)
    for label, reason in stats.failed_outputs.items():
        print(f"output {label} stopped early: {reason}; what it wrote before stays valid")
    bound = max(summary["stages"], key=lambda k: summary["stages"][k]["median_ms"])
    print(f"the slowest stage is {bound} ({summary['stages'][bound]['median_ms']:.1f} ms median)")
    return 0


def _say_damaged(damaged: dict) -> None:
    """One line naming the frames a recording skipped, if any."""
    if damaged:
        listed = ", ".join(f"{i} ({reason})" for i, reason in sorted(damaged.items())[:10])
        more = f" and {len(damaged) - 10} more" if len(damaged) > 10 else ""
        print(f"skipped {len(damaged)} damaged frame{'s' if len(damaged) > 1 else ''}: {listed}{more} "
              "(--strict refuses such recordings)")


def _recording_tee(source, folder):
    """A camera source that also writes every frame it yields into a new recording."""
    from rgbd_retarget.tracking.capture.recording import RecordingWriter

    writer = RecordingWriter(folder, source.intrinsics, device="live")

    class Tee:
        intrinsics, fps = source.intrinsics, getattr(source, "fps", 30.0)

        def __iter__(self):
            for frame in source:
                writer.write(frame.color, frame.depth, frame.timestamp_ns)
                yield frame

        def close(self):
            source.close()
            writer.close()

    return Tee()
