"""A face that goes and comes back, and a second face: the session keeps going, holds the nearer face and says
when the face went and came back, while it runs and at its end."""

import json

import cv2
import numpy as np

from rgbd_retarget.tracking.presence import Presence


def records(statuses, fps=30.0):
    return [{"frame": i, "timestamp_ns": int(i * 1e9 / fps), "status": s} for i, s in enumerate(statuses)]


def test_a_face_gone_is_said_once_and_back_with_how_long_short_gaps_only_counted():
    statuses = ["tracked"] * 30 + ["lost"] * 60 + ["tracked"] * 30 + ["lost"] * 5 + ["tracked"] * 10 + ["lost"] * 20
    presence = Presence()
    said = [(r["frame"], line) for r in records(statuses) if (line := presence.note(r))]
    assert said == [(45, "no face since 1.0 s (frame 30); going on"),
                    (90, "the face is back at 3.0 s (frame 90) after 2.0 s"),
                    (150, "no face since 4.5 s (frame 135); going on")]  # the 5 frames between are not said
    summary = presence.summary()  # the last 20 frames end the source without a face: 0.67 s, named too
    assert summary == ("no face for 2.7 s in all: frames 30-89 (2.0 s from 1.0 s), "
                       "frames 135-154 (0.7 s from 4.5 s)"), summary
    assert [(g.first, g.last) for g in presence.gaps] == [(30, 89), (135, 154)]
    assert Presence().summary() is None


def real_clip(path, frame, clip="bbaf2n.mpg", frames=75, size=(360, 288), fps=25):
    """A real clip written again to `path`, each frame as `frame` makes it of the clip's."""
    from rgbd_retarget.app.data import data_dir

    source = cv2.VideoCapture(str(data_dir() / "real" / clip))
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        ok, image = source.read()
        assert ok
        out.write(frame(i, image))
    out.release()
    return path


def test_of_two_real_faces_the_nearer_is_held(tmp_path):
    """A clip beside a copy of itself at half its size, mirrored: MediaPipe's landmarker alone finds the small
    face and follows it in every frame; the tracker holds the near one in every frame."""
    from rgbd_retarget.app.cli import main

    def beside(i, image):
        canvas = np.zeros((512, 768, 3), np.uint8)
        canvas[:, :512] = image
        canvas[128:384, 512:] = cv2.resize(image[:, ::-1], (256, 256))
        return canvas

    clip = real_clip(tmp_path / "two.mp4", beside, "lp_d3.mp4", frames=30, size=(768, 512), fps=30)
    assert main(["track", str(clip), "-o", str(tmp_path / "t.jsonl")]) == 0
    records = [json.loads(line) for line in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert [r["status"] for r in records] == ["tracked"] * 30
    assert all(max(p[0] for p in r["landmarks2d"] if p) < 512 for r in records)


def test_track_and_replay_say_where_a_real_clip_had_no_face(ict, tmp_path, capsys):
    """A real clip (25 fps) with 1.2 s of grey in its middle, as a user brings it: `retarget track` names the
    frames, tracks the face on both sides, and `retarget replay` says when it went and came back."""
    from rgbd_retarget.app.cli import main

    clip = real_clip(tmp_path / "gap.mp4", lambda i, image: np.full_like(image, 120) if 20 <= i < 50 else image)
    assert main(["track", str(clip), "-o", str(tmp_path / "t.jsonl")]) == 0
    printed = capsys.readouterr().out
    assert "45 of 75 frames tracked" in printed and "no face for 1.2 s in all: frames 20-49 (1.2 s from 0.8 s)" \
        in printed, printed
    status = [json.loads(line)["status"] for line in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert status == ["tracked"] * 20 + ["lost"] * 30 + ["tracked"] * 25

    from rgbd_retarget.keyshapes.files.model_io import save_model

    save_model(tmp_path / "rig.glb", ict.with_shapes(ict.deltas[[ict.index("jawOpen")]], ["jawOpen"]))
    assert main(["replay", str(clip), "--rig", str(tmp_path / "rig.glb"), "--every-frame",
                 "--osc", "127.0.0.1:39541"]) == 0
    printed = capsys.readouterr().out
    assert "no face since 0.8 s (frame 20); going on" in printed, printed
    assert "the face is back at 2.0 s (frame 50) after 1.2 s" in printed, printed
    assert printed.index("going on") < printed.index("is back") < printed.index("done:")
