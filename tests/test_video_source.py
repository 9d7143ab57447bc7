"""A video file as a source (`retarget track|replay clip.mp4`): the synthetic performer filmed as a webcam does,
written as an MP4 at 25 fps, tracked from the file against its truth; its clock from the container; played at
that clock; a file that is no video refused in one line."""

import json
import time

import cv2
import numpy as np
import pytest

from rgbd_retarget.app.cli import main
from rgbd_retarget.tracking.capture.sources import open_replay
from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook

FPS = 25.0


@pytest.fixture(scope="module")
def clip(ict, tmp_path_factory):
    """Performance 13 as a webcam films it (60 frames), written as MP4; its truth, and the camera's field of
    view (57°, which `--fov` is told)."""
    frames = list(Synthetic(ict, frames=60, seed=13, webcam=WebcamLook()))
    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    k = frames[0][0].intrinsics
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (k.width, k.height))
    for frame, _ in frames:
        writer.write(cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
    writer.release()
    fov = float(np.degrees(2 * np.arctan(k.width / 2 / k.fx)))
    return path, [truth for _, truth in frames], fov


def test_a_video_file_is_tracked_at_its_own_clock(clip, tmp_path, capsys):
    path, truth, fov = clip
    out = tmp_path / "track.jsonl"
    assert main(["track", str(path), "-o", str(out), "--fov", f"{fov:.3f}"]) == 0
    printed = capsys.readouterr().out
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert f"of {len(truth)} frames tracked" in printed and len(records) == len(truth)
    # the container's clock: frame i at i / 25 s
    assert [r["timestamp_ns"] for r in records] == [round(i * 1e9 / FPS) for i in range(len(truth))]
    assert sum(r["status"] == "tracked" for r in records) >= len(truth) - 2
    jaw = np.array([r["weights"]["jawOpen"] for r in records])[12:]  # after the calibration's second
    true_jaw = np.array([t["weights"]["jawOpen"] for t in truth])[12:]
    assert np.corrcoef(jaw, true_jaw)[0, 1] > 0.8
    # the head where the camera saw it: the field of view sets the distance
    depth = np.median([r["pose"]["t"][2] for r in records])
    true_depth = np.median([t["pose"]["t"][2] for t in truth])
    assert abs(depth / true_depth - 1) < 0.15


def test_a_replayed_video_plays_at_its_clock(clip):
    path, truth, _ = clip
    source = open_replay(path)
    start = time.perf_counter()
    count = sum(1 for _ in source)
    seconds = time.perf_counter() - start
    source.close()
    assert count == len(truth)
    assert seconds >= 0.95 * (len(truth) - 1) / FPS  # paced like a camera, not as fast as it decodes


@pytest.mark.parametrize("content,message", [
    (b"\x00" * 5000, "cannot decode this video"),
    (None, "no such video file"),
])
def test_a_file_that_is_no_video_is_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "broken.mp4"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "track.jsonl"
    assert main(["track", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_field_of_view_no_camera_has_is_one_line(clip, tmp_path, capsys):
    assert main(["track", str(clip[0]), "-o", str(tmp_path / "t.jsonl"), "--fov", "5"]) == 2
    err = capsys.readouterr().err
    assert "--fov 5: a camera's horizontal field of view in degrees" in err and len(err.strip().splitlines()) == 1
