"""Sessions and outputs: replay into files, VMC packets on 127.0.0.1, dropping, Ctrl-C (the demo: test_wheel, from a
fresh clone)."""

import os
import subprocess
import threading
import time

import cv2
import numpy as np
import pytest

from rgbd_retarget.app.sessions.outputs import VideoOutput, VmcOutput
from rgbd_retarget.app.sessions.session import Session, Views
from rgbd_retarget.keyshapes.arkit import ARKIT_52, to_arkit
from rgbd_retarget.render.context import headless_context
from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook
from rgbd_retarget.tracking.tracker import Tracker


def test_arkit_alias_table():
    assert len(ARKIT_52) == 52 == len(set(ARKIT_52))
    out = to_arkit({"eyeBlink_L": 0.8, "browInnerUp_L": 0.2, "browInnerUp_R": 0.6, "jawOpen": 0.5})
    assert out["eyeBlinkLeft"] == 0.8 and out["browInnerUp"] == pytest.approx(0.4) and out["jawOpen"] == 0.5
    assert out["tongueOut"] == 0.0 and len(out) == 52


@pytest.fixture(scope="module")
def rig(ict):
    names = ["jawOpen", "eyeBlink_L", "eyeBlink_R", "mouthSmile_L"]
    return ict.with_shapes(ict.deltas[[ict.index(n) for n in names]], names)


@pytest.fixture(scope="module")
def recording(ict, tmp_path_factory):
    from rgbd_retarget.tracking.capture.synthetic import write_synthetic

    folder = tmp_path_factory.mktemp("rec") / "synth"
    write_synthetic(folder, Synthetic(ict, frames=8, seed=3))
    return folder


def test_replay_every_frame_writes_a_video_and_frames(ict, rig, recording, tmp_path, capsys):
    from rgbd_retarget.app.cli import main
    from rgbd_retarget.keyshapes.files.model_io import save_model

    save_model(tmp_path / "rig.glb", rig)
    code = main(["replay", str(recording), "--rig", str(tmp_path / "rig.glb"), "--every-frame",
                 "--video", str(tmp_path / "out.mp4"), "--frames", str(tmp_path / "frames")])
    out = capsys.readouterr().out
    assert code == 0 and "slowest stage" in out and "colour only" not in out
    cap = cv2.VideoCapture(str(tmp_path / "out.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 8
    pngs = sorted((tmp_path / "frames").glob("*.png"))
    assert len(pngs) == 8
    image = cv2.imread(str(pngs[4]))
    assert image.shape[0] == 480 and image.shape[1] > 3 * 480  # camera | fit | avatar
    assert main(["replay", str(recording), "--rig", str(tmp_path / "rig.glb")]) == 2  # no output named


def test_replay_plays_at_the_recordings_pace_and_its_video_lasts_as_long(ict, rig, recording, tmp_path, capsys):
    """By default `replay` plays the recording as the camera gave it: the wall clock and the video both take the
    recording's 8 frames' time, and the rate it reports is per second of the recording."""
    from rgbd_retarget.app.cli import main
    from rgbd_retarget.keyshapes.files.model_io import save_model

    save_model(tmp_path / "rig.glb", rig)
    code = main(["replay", str(recording), "--rig", str(tmp_path / "rig.glb"), "--avatar-video",
                 str(tmp_path / "a.mp4"), "--no-calibrate"])
    out = capsys.readouterr().out
    assert code == 0
    cap = cv2.VideoCapture(str(tmp_path / "a.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 8 and cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    assert "in 8 (0.27 s at 30 fps)" in out and f"{tmp_path / 'a.mp4'}: 0.27 s, 8 frames at 30 fps" in out
    shown = float(out.split("shown ")[1].split("(")[1].split("/s")[0])
    assert 0 < shown <= 30.0


def test_a_colour_only_recording_says_so_in_the_session_line_and_caption(ict, rig, tmp_path, capsys):
    from rgbd_retarget.app.cli import main
    from rgbd_retarget.app.sessions.session import Stats
    from rgbd_retarget.keyshapes.files.model_io import save_model
    from rgbd_retarget.tracking.capture.synthetic import write_synthetic

    write_synthetic(tmp_path / "cam", Synthetic(ict, frames=4, seed=3, webcam=WebcamLook()))
    save_model(tmp_path / "rig.glb", rig)
    code = main(["replay", str(tmp_path / "cam"), "--rig", str(tmp_path / "rig.glb"), "--every-frame",
                 "--avatar-video", str(tmp_path / "a.mp4"), "--no-calibrate"])
    out = capsys.readouterr().out
    assert code == 0 and "colour only  in 4 " in out
    frames = [f for f, _ in Synthetic(ict, frames=2, seed=3)]
    stats = Stats()
    stats.note_in(0, frames[0].__class__(frames[0].color, 0 * frames[0].depth, frames[0].intrinsics, 0, 0))
    assert stats.overlay().endswith("colour only") and not stats.summary()["depth"]
    stats.note_in(1, frames[1])
    assert "colour only" not in stats.overlay() + stats.line() and stats.summary()["depth"]


def test_views_draw_only_the_pictures_asked_for(ict, rig, recording):
    from rgbd_retarget.tracking.capture.recording import Recording

    frame = next(iter(Recording(recording)))
    record = Tracker(ict).track(frame)
    views = Views(headless_context(), ict, rig, frame.intrinsics)
    everything = views.make(frame, record, ["x"])
    assert set(everything) == {"record", "camera", "fit", "avatar", "side_by_side"}
    avatar_only = views.make(frame, record, ["x"], wanted={"avatar"})
    assert set(avatar_only) == {"record", "avatar"}
    np.testing.assert_array_equal(avatar_only["avatar"], everything["avatar"])
    assert set(views.make(frame, record, ["x"], wanted={"fit"})) == {"record", "fit"}


def test_vmc_packets_reach_a_local_receiver(ict, rig, recording):
    """Every frame's bundle as VMC receivers read it: OK (loaded, calibration state, mode, tracking: 0 on the two
    frames made faceless), the time, the root at the origin, the 52 shapes, Apply, and the head and eye bones
    where the face was found."""
    from pythonosc.dispatcher import Dispatcher
    from pythonosc.osc_server import ThreadingOSCUDPServer

    from rgbd_retarget.tracking.capture.recording import Recording

    faceless = {0, 1}  # at the start: the tracker carries a face box on from a tracked frame

    class SomeFaceless(Recording):
        def __iter__(self):
            for frame in super().__iter__():
                if frame.index in faceless:
                    frame.color[:] = 128
                yield frame

    got = []
    dispatcher = Dispatcher()
    dispatcher.set_default_handler(lambda address, *args: got.append((address, args)))
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    port = server.server_address[1]
    try:
        Session(SomeFaceless(recording), Tracker(ict), [VmcOutput(f"127.0.0.1:{port}")], every_frame=True,
                report=None).run()
        deadline = time.time() + 3
        while time.time() < deadline and sum(a == "/VMC/Ext/Blend/Apply" for a, _ in got) < 8:
            time.sleep(0.05)
    finally:
        server.shutdown()
    applies = sum(a == "/VMC/Ext/Blend/Apply" for a, _ in got)
    assert applies == 8
    oks = [args for a, args in got if a == "/VMC/Ext/OK"]
    assert len(oks) == 8 and all(len(o) == 4 and o[0] == 1 and o[1] == 0 and o[2] == 0 for o in oks)
    assert sorted(o[3] for o in oks) == [0] * len(faceless) + [1] * (8 - len(faceless))
    roots = [args for a, args in got if a == "/VMC/Ext/Root/Pos"]
    assert roots == [("root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)] * 8
    times = [args[0] for a, args in got if a == "/VMC/Ext/T"]  # each frame's capture time from the start
    np.testing.assert_allclose(sorted(times), np.arange(8) / 30.0, atol=1e-6)
    values = [args for a, args in got if a == "/VMC/Ext/Blend/Val"]
    assert len(values) == 8 * 52 and {v[0] for v in values} == set(ARKIT_52)
    assert all(0.0 <= v[1] <= 1.0 for v in values)
    bones = [args for a, args in got if a == "/VMC/Ext/Bone/Pos"]
    assert bones and all(len(b) == 8 for b in bones)
    assert {b[0] for b in bones} == {"Head", "LeftEye", "RightEye"}
    assert sum(b[0] == "Head" for b in bones) == sum(b[0] == "LeftEye" for b in bones) == 8 - len(faceless)
    assert all(np.linalg.norm(b[4:]) == pytest.approx(1.0, abs=1e-5) for b in bones)


def test_eye_bones_turn_the_way_the_eyes_look():
    """An eye bone's turn takes the forward to the gaze as the head's positions go to Unity (x and y kept, z
    flipped): a look to the subject's left (+x in the model's frame), a look up (+y)."""
    from scipy.spatial.transform import Rotation

    from rgbd_retarget.app.sessions.outputs import eye_rotations_unity

    def forward(gaze):
        q = eye_rotations_unity({"gaze": {"left": gaze, "right": gaze}})["LeftEye"]
        # undo Unity's handedness (z flips) to apply the turn to the model's forward, then flip back
        qx, qy, qz, qw = q
        v = Rotation.from_quat([-qx, -qy, qz, qw]).apply([0, 0, 1])
        return np.array([v[0], v[1], -v[2]])

    left = np.array([np.sin(0.3), 0, np.cos(0.3)])
    np.testing.assert_allclose(forward(left), [left[0], 0, -left[2]], atol=1e-9)
    up = np.array([0, np.sin(0.2), np.cos(0.2)])
    np.testing.assert_allclose(forward(up), [0, up[1], -up[2]], atol=1e-9)


class Slow:
    """An output that takes `delay` seconds a frame, and can raise Ctrl-C after `stop_after` frames."""

    def __init__(self, delay=0.0, stop_after=None):
        self.delay, self.stop_after, self.count, self.closed = delay, stop_after, 0, False

    def write(self, item):
        time.sleep(self.delay)
        self.count += 1
        if self.stop_after is not None and self.count >= self.stop_after:
            raise KeyboardInterrupt

    def close(self):
        self.closed = True


class Paced:
    """A recording played at its frame rate, like a camera."""

    def __init__(self, recording, fps=30.0):
        self.recording, self.fps, self.intrinsics = recording, fps, recording.intrinsics

    def __iter__(self):
        for i in range(3):
            for frame in self.recording:
                time.sleep(1 / self.fps)
                yield frame

    def close(self):
        self.recording.close()


def test_a_slow_stage_drops_stale_frames_instead_of_building_latency(ict, recording):
    from rgbd_retarget.tracking.capture.recording import Recording

    slow = Slow(delay=0.12)
    stats = Session(Paced(Recording(recording)), Tracker(ict), [slow], report=None).run()
    assert stats.frames_in == 24 and stats.dropped > 5 and stats.out < 20
    assert np.median(stats.latency) < 0.4  # a queue of 24 frames at 120 ms each would be seconds
    assert slow.closed


def test_ctrl_c_ends_cleanly_and_flushes_files(ict, rig, recording, tmp_path):
    from rgbd_retarget.tracking.capture.recording import Recording

    video = VideoOutput(tmp_path / "v.mp4")
    stopper = Slow(stop_after=4)
    views = Views(headless_context(), ict, rig, Recording(recording).intrinsics)
    Session(Recording(recording), Tracker(ict), [video, stopper], views, every_frame=True, report=None).run()
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 4 and stopper.closed
    assert not list(tmp_path.glob(".*part*"))


def test_the_fit_is_drawn_with_the_calibrated_model(ict, rig, recording):
    """The tracker calibrates in its process; the session's fit view then draws the user's model it sent back."""
    from rgbd_retarget.tracking.calibration import CalibrationOptions
    from rgbd_retarget.tracking.process import TrackerProcess
    from rgbd_retarget.tracking.capture.recording import Recording

    class Fits(Slow):
        picture = "fit"

        def write(self, item):
            super().write(item)
            self.last = item["fit"]

    frames = Recording(recording)
    views = Views(headless_context(), ict, rig, frames.intrinsics)
    tracker = TrackerProcess(ict, calibration=CalibrationOptions(seconds=0.1))
    fits = Fits()
    try:
        Session(frames, tracker, [fits], views, every_frame=True, report=None).run()
    finally:
        tracker.close()
    assert tracker.model is not ict and tracker.model.names == ict.names
    assert not np.allclose(tracker.model.neutral, ict.neutral)
    assert views.source_model is tracker.model and fits.count == 8 and fits.last.shape == (480, 640, 3)


def test_a_restarted_tracker_keeps_its_calibration(ict, recording):
    import os
    import signal

    from rgbd_retarget.tracking.calibration import CalibrationOptions
    from rgbd_retarget.tracking.process import TrackerProcess
    from rgbd_retarget.tracking.capture.recording import Recording

    frames = list(Recording(recording))
    tracker = TrackerProcess(ict, calibration=CalibrationOptions(seconds=0.1), background=False)
    try:
        for frame in frames[:6]:
            tracker.track(frame)
        calibrated = tracker.model
        assert calibrated is not ict
        os.kill(tracker._process.pid, signal.SIGKILL)
        record = tracker.track(frames[6])
        assert tracker.restarts == 1 and tracker.model is calibrated and record["status"] == "tracked"
        # the new child sends no model of its own: it resumed the calibration instead of making another
    finally:
        tracker.close()


def test_arkit_weights_keep_the_jaw_and_mouth_sideways():
    # jawLeft is a motion to the left, not the left half of a jaw: it was read as "jaw_L" and sent as 0
    w = to_arkit({"jawLeft": 0.7, "mouthRight": 0.4, "eyeBlink_L": 0.9, "browInnerUp_L": 1.0})
    assert w["jawLeft"] == 0.7 and w["mouthRight"] == 0.4 and w["eyeBlinkLeft"] == 0.9 and w["browInnerUp"] == 0.5


def test_replay_skips_damaged_frames_and_says_which(ict, rig, recording, tmp_path, capsys):
    import shutil

    from rgbd_retarget.app.cli import main
    from rgbd_retarget.keyshapes.files.model_io import save_model

    damaged = tmp_path / "damaged"
    shutil.copytree(recording, damaged)
    colour = damaged / "color" / "000002.png"
    colour.write_bytes(colour.read_bytes()[:500])  # truncated by a full disk or a bad copy
    (damaged / "depth" / "000005.png").unlink()
    save_model(tmp_path / "rig.glb", rig)
    assert main(["replay", str(damaged), "--rig", str(tmp_path / "rig.glb"), "--every-frame", "--no-calibrate",
                 "--frames", str(tmp_path / "frames")]) == 0
    out = capsys.readouterr().out
    assert len(list((tmp_path / "frames").glob("*.png"))) == 6  # 8 frames, the 2 damaged ones left out
    assert "damaged 2" in out
    assert "skipped 2 damaged frames: 2 (colour image cannot be decoded), 5 (no depth image)" in out
    assert main(["replay", str(damaged), "--rig", str(tmp_path / "rig.glb"), "--every-frame", "--strict",
                 "--frames", str(tmp_path / "strict")]) == 2
    err = capsys.readouterr().err
    assert "frame 2" in err or "frame 5" in err
    assert err.count("\n") == 1 and not (tmp_path / "strict").exists()


def test_an_output_that_fails_stops_alone(ict, recording, tmp_path):
    """A folder that turns into something it cannot write into mid-session (a path another program took over,
    as a full disk or an unmounted one would also fail): that output stops with one line, the other gets every
    frame, and the session ends normally."""
    import shutil

    from rgbd_retarget.app.sessions.outputs import FramesOutput
    from rgbd_retarget.tracking.capture.recording import Recording

    class Vanishing(FramesOutput):
        def write(self, item):
            if self.count == 3:
                shutil.rmtree(self.folder)
                self.folder.write_text("not a folder any more")
            super().write(item)

    doomed, kept = Vanishing(tmp_path / "doomed", picture="avatar"), FramesOutput(tmp_path / "kept", picture="avatar")
    lines = []
    views = Views(headless_context(), ict, ict, Recording(recording).intrinsics)
    stats = Session(Recording(recording), Tracker(ict), [doomed, kept], views, every_frame=True,
                    report=lines.append).run()
    assert len(list((tmp_path / "kept").glob("*.png"))) == 8 and stats.out == 8
    assert list(stats.failed_outputs) == [str(tmp_path / "doomed")]
    assert any("stopped" in line and "doomed" in line and "1 other output" in line for line in lines)
    assert "Error" in stats.summary()["failed_outputs"][str(tmp_path / "doomed")]


@pytest.fixture
def tiny_disk(tmp_path):
    """A 6 MB filesystem of its own (tmpfs), to fill up on purpose; this machine's CI runs as root."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    folder = tmp_path / "tiny"
    folder.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(folder)], check=True)
    yield folder
    subprocess.run(["umount", str(folder)], check=True)


def test_a_full_disk_stops_its_video_alone_and_the_video_plays(ict, rig, recording, tiny_disk, tmp_path):
    from rgbd_retarget.app.sessions.outputs import FramesOutput
    from rgbd_retarget.tracking.capture.recording import Recording

    disk = os.statvfs(tiny_disk)
    free = disk.f_bavail * disk.f_frsize
    (tiny_disk / "ballast").write_bytes(b"\0" * (free - (4 << 20) + (64 << 10)))  # 64 KB into the reserve
    video = VideoOutput(tiny_disk / "v.mp4", picture="avatar")
    kept = FramesOutput(tmp_path / "kept", picture="avatar")
    lines = []
    views = Views(headless_context(), ict, rig, Recording(recording).intrinsics)
    stats = Session(Recording(recording), Tracker(ict), [video, kept], views, every_frame=True,
                    report=lines.append).run()
    assert len(list((tmp_path / "kept").glob("*.png"))) == 8 and str(tiny_disk / "v.mp4") in stats.failed_outputs
    assert any("nearly full" in line for line in lines)
    cap = cv2.VideoCapture(str(tiny_disk / "v.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()  # before the disk is unmounted
    assert n == video.count == 1  # stopped at the first frame that found the disk nearly full, and it plays


def test_a_lost_gl_context_is_made_anew(ict, rig, recording, tmp_path):
    """A driver reset, as moderngl sees it: the views' context released under them after the third frame."""
    from rgbd_retarget.app.sessions.outputs import FramesOutput
    from rgbd_retarget.tracking.capture.recording import Recording

    class Resetting(FramesOutput):
        def write(self, item):
            super().write(item)
            if self.count == 3:
                views.ctx.release()

    views = Views(headless_context(), ict, rig, Recording(recording).intrinsics)
    out = Resetting(tmp_path / "frames", picture="avatar")
    lines = []
    session = Session(Recording(recording), Tracker(ict), [out], views, every_frame=True, report=lines.append,
                      new_context=headless_context)
    stats = session.run()
    assert stats.out == 8 and stats.contexts == 1 and session.views is not views
    assert any("GL context was lost" in line for line in lines)
    first, last = (cv2.imread(str(p)) for p in sorted((tmp_path / "frames").glob("*.png"))[::7])
    assert last.std() > 5 and last.shape == first.shape  # the new context draws the avatar, not a blank


def test_an_arkit_named_whole_body_avatar_is_driven_and_framed_on_its_head(ict, rig, recording):
    """A rig with ARKit's names (a VRM's perfect sync) moves with the tracked ICT-named weights, and a body
    below the head (a still part) does not pull the camera back from the face."""
    from rgbd_retarget.keyshapes import BlendshapeModel
    from rgbd_retarget.keyshapes.arkit import ict_name
    from rgbd_retarget.tracking.capture.recording import Recording

    arkit = {ict_name(n): n for n in ARKIT_52}
    named = rig.with_shapes(rig.deltas, [arkit[n] for n in rig.names])
    assert "jawOpen" in named.names and "eyeBlinkLeft" in named.names
    body = np.array([[x, y, z] for x in (-0.3, 0.3) for y in (-1.5, -0.3) for z in (-0.1, 0.1)])
    box = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                    [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]) + named.n_vertices
    whole = BlendshapeModel(np.r_[named.neutral, body], np.r_[named.faces, box],
                            np.concatenate([named.deltas, np.zeros((named.n_shapes, 8, 3))], axis=1), named.names,
                            landmarks=named.landmarks)
    frame = next(iter(Recording(recording)))
    views = Views(headless_context(), ict, whole, frame.intrinsics)
    head_only = Views(headless_context(), ict, named, frame.intrinsics)
    np.testing.assert_allclose(views.t0, head_only.t0, atol=1e-9)  # the same framing: the body is ignored
    rest = {"status": "lost", "weights": {}}
    still = views.make(frame, rest, [], wanted={"avatar"})["avatar"]
    record = {"status": "tracked", "pose": {"R": np.diag([1.0, -1, -1]).tolist(), "t": [0, 0, 0.5]},
              "weights": {"jawOpen": 1.0}}
    opened = views.make(frame, record, [], wanted={"avatar"})["avatar"]
    assert (np.abs(opened.astype(int) - still.astype(int)).sum(axis=2) > 30).sum() > 500


def test_the_camera_view_draws_where_each_eye_looks():
    from rgbd_retarget.app.sessions.outputs import annotate
    from rgbd_retarget.render.camera import MODEL_TO_CAMERA

    image = np.zeros((100, 200, 3), np.uint8)
    # the head facing the camera; the left eye looks to the subject's left, the right eye up
    record = {"status": "tracked", "pose": {"R": MODEL_TO_CAMERA.tolist(), "t": [0, 0, 0.5]},
              "gaze": {"left": [0.6, 0.0, 0.8], "right": [0.0, 0.6, 0.8]}, "pupils2d": [[100, 50], [40, 50]]}
    drawn = annotate(image, record, []).any(axis=2)
    # facing the camera, the subject's left is the image's right, and up is up the image
    assert drawn[50, 115:120].all() and not drawn[50, 80:95].any()
    assert drawn[30:35, 40].all() and not drawn[55:70, 40].any()


def test_an_encoder_error_comes_back_on_a_later_write(tmp_path, monkeypatch):
    """The video encodes on its own thread: what goes wrong there is raised by a later write, and writes
    after it neither hang (the thread goes on draining) nor encode."""
    video = VideoOutput(tmp_path / "v.mp4", picture="p")
    calls = []

    def broken(image, times):
        calls.append(image.shape)
        raise RuntimeError("the encoder broke")

    monkeypatch.setattr(video, "_encode", broken)
    with pytest.raises(RuntimeError, match="encoder broke"):
        for i in range(20):
            video.write({"p": np.zeros((48, 64, 3), np.uint8), "record": {"frame": i, "timestamp_ns": i * 33_333_333}})
    video.close()  # already raised: closing says nothing more
    assert calls == [(48, 64, 3)] and not (tmp_path / "v.mp4").exists()
