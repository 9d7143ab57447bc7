"""Real faces (the data folder's real/ clips, no truth) tracked as `retarget track clip` tracks them, against the
frames labelled by looking (`tests/labels/real.json`). Per clip: the larger eyeBlink on open-eye frames
(median, p95, share above 0.5), on shut ones (median, how many read over 0.5, and the blinks' peaks: the most
within `REACH` frames of each labelled frame, the labels being frames inside a blink, not its extent), on winks
the shut eye's (and its peak) and the open one's, the brows (the largest of browInnerUp and browOuterUp) raised
and at rest, mouthSmile (the larger side) on smiling frames and on the others, jawOpen wide open and closed,
mouthPucker pushed out and at rest, and
the tracker's milliseconds a frame (median); and over every tracked frame, labelled or not, the larger eyeBlink's
median and share above 0.5 (a clip without labels, named on the command line, gets that alone).

Three ways a clip, in one run: ours with MediaPipe's points and scores (`--landmarks mediapipe`), ours with dlib's
(`--landmarks dlib`), and MediaPipe's raw ARKit scores (browInnerUp for both halves), what webcam VTuber tools
drive avatars with.

    python benchmarks/bench_real.py [CLIP ...]   (default: the labelled clips)
    python benchmarks/bench_real.py --figure docs/real-lp_d3.png

`--figure` draws the README's picture of one clip (`FIGURE`) tracked as `retarget replay clip` tracks it, a row
for each of a few labelled frames: its points (MediaPipe's, the pupils found) | the fitted source model | the
demo's cartoon driven by the weights. The camera's pixels are left out, on black: the clips are not the
project's to copy (the data folder's rule); `retarget replay CLIP --frames DIR` shows them on a user's machine.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
from common import machine, private_cache

private_cache()
machine()
from rgbd_retarget.app.data import data_dir, face_landmarker_model, ict_dir  # noqa: E402
from rgbd_retarget.keyshapes.source.ict import load_ict  # noqa: E402
from rgbd_retarget.tracking.calibration import CalibrationOptions  # noqa: E402
from rgbd_retarget.tracking.capture.video import VideoFile  # noqa: E402
from rgbd_retarget.tracking.face_mesh import FaceMesh, arkit_columns, model_scores  # noqa: E402
from rgbd_retarget.tracking.tracker import Tracker  # noqa: E402

WAYS = ("ours, mediapipe", "ours, dlib", "MediaPipe raw")

LABELS = json.loads((Path(__file__).resolve().parents[1] / "tests" / "labels" / "real.json").read_text())["clips"]


def track(model, clip: str, way: str):
    """Every frame's weights (None where not tracked) and milliseconds a frame."""
    if way == "MediaPipe raw":
        mesh, columns = FaceMesh(face_landmarker_model()), arkit_columns(model.names)
    else:
        tracker = Tracker(model, calibration=CalibrationOptions(),
                          detector=face_landmarker_model() if way == "ours, mediapipe" else "dlib")
    weights, ms = [], []
    for frame in VideoFile(data_dir() / "real" / clip):
        t = time.perf_counter()
        if way == "MediaPipe raw":
            seen = mesh.observe(frame.color, frame.timestamp_ns)
            w = None if seen is None else dict(zip(model.names, np.nan_to_num(model_scores(seen[1], columns))))
        else:
            record = tracker.track(frame)
            w = record["weights"] if record["status"] == "tracked" else None
        ms.append(1000 * (time.perf_counter() - t))
        weights.append(w)
    return weights, float(np.median(ms))


REACH = 2  # frames either side of a labelled shut eye a blink's peak may lie (80 ms at 25 fps): a lid seen shut
# in one frame is read shut a frame or two later (lp_d3's right wink: 0.21, 0.62, then 0.93; MediaPipe's own
# blink score 0.27 in the first), as MediaPipe's raw scores are


def at(weights, frames, read):
    return np.array([np.nan if weights[i] is None else read(weights[i]) for i in frames])


def peaks(weights, frames, read):
    """The most `read` gives within `REACH` frames of each of `frames` (NaN where none of them is tracked)."""
    near = lambda i: [w for w in weights[max(i - REACH, 0): i + REACH + 1] if w is not None]  # noqa: E731
    return np.array([max(map(read, near(i)), default=np.nan) for i in frames])


def main():
    model = load_ict(ict_dir())
    clips = sys.argv[1:] or sorted(LABELS)
    larger = lambda a, b: lambda w: max(w[a], w[b])  # noqa: E731
    blink, smile = larger("eyeBlink_L", "eyeBlink_R"), larger("mouthSmile_L", "mouthSmile_R")
    for clip, way in ((c, w) for c in clips for w in WAYS):
        labels = LABELS.get(clip, {})
        weights, ms = track(model, clip, way)
        every = np.array([blink(w) for w in weights if w is not None])
        parts = [f"every frame {np.median(every):.2f} / {np.mean(every > 0.5):.0%} over 0.5"]
        if "eyes_open" in labels:
            opened = at(weights, labels["eyes_open"], blink)
            parts.append(f"open eyes {np.nanmedian(opened):.2f} / p95 {np.nanpercentile(opened, 95):.2f} / "
                         f"{np.mean(opened > 0.5):.0%} over 0.5 ({len(opened)})")
        if "eyes_shut" in labels:
            shut = at(weights, labels["eyes_shut"], blink)
            top = peaks(weights, labels["eyes_shut"], blink)
            parts.append(f"shut {np.nanmedian(shut):.2f}, {int((shut > 0.5).sum())} of {len(shut)} over 0.5 "
                         f"(peaks {np.nanmedian(top):.2f}, {int((top > 0.5).sum())} over 0.5)")
        for side, shut_eye, open_eye in (("left", "eyeBlink_L", "eyeBlink_R"), ("right", "eyeBlink_R", "eyeBlink_L")):
            if f"wink_{side}" in labels:
                frames = labels[f"wink_{side}"]
                shut = np.nanmedian(at(weights, frames, lambda w: w[shut_eye]))
                top = np.nanmedian(peaks(weights, frames, lambda w: w[shut_eye]))
                other = np.nanmedian(at(weights, frames, lambda w: w[open_eye]))
                parts.append(f"{side} winks: the shut eye {shut:.2f} (peaks {top:.2f}), the open one {other:.2f}")
        if "brows_raised" in labels:
            brows = lambda w: max(w[n] for n in ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L",  # noqa: E731
                                                 "browOuterUp_R"))
            parts.append(f"brows raised {np.nanmedian(at(weights, labels['brows_raised'], brows)):.2f} against "
                         f"{np.nanmedian(at(weights, labels['brows_rest'], brows)):.2f} at rest")
        if "smile" in labels:
            parts.append(f"smile {np.nanmedian(at(weights, labels['smile'], smile)):.2f} against "
                         f"{np.nanmedian(at(weights, labels['no_smile'], smile)):.2f} without")
        if "jaw_open" in labels:
            parts.append(f"jawOpen wide {np.nanmedian(at(weights, labels['jaw_open'], lambda w: w['jawOpen'])):.2f}"
                         f" against {np.nanmedian(at(weights, labels['mouth_closed'], lambda w: w['jawOpen'])):.2f}"
                         " closed")
        if "pucker" in labels:
            parts.append(f"pucker {np.nanmedian(at(weights, labels['pucker'], lambda w: w['mouthPucker'])):.2f}"
                         f" against {np.nanmedian(at(weights, labels['no_pucker'], lambda w: w['mouthPucker'])):.2f}"
                         " at rest")
        tracked = sum(w is not None for w in weights)
        print(f"{clip} ({way}): {tracked} of {len(weights)} frames tracked, {ms:.1f} ms a frame; " + "; ".join(parts),
              flush=True)


FIGURE = ("lp_d3.mp4", (("at rest", 0), ("left wink", 11), ("right wink", 44), ("brows raised", 319),
                       ("mouth open", 341)))


def figure(path: Path):
    import cv2

    from rgbd_retarget.app.sessions.demo import demo_rig
    from rgbd_retarget.app.sessions.session import Views
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png
    from rgbd_retarget.tracking.capture.frames import RGBDFrame

    clip, rows = FIGURE
    model = load_ict(ict_dir())
    tracker = Tracker(model, calibration=CalibrationOptions(), detector=face_landmarker_model())
    source = VideoFile(data_dir() / "real" / clip)
    views = Views(headless_context(), model, demo_rig(model), source.intrinsics)
    wanted, pictures = dict((i, name) for name, i in rows), []
    for frame in source:
        record = tracker.track(frame)
        views.follow(tracker.model)  # the user's model once calibrated, as a session draws it
        if frame.index in wanted:
            black = RGBDFrame(np.zeros_like(frame.color), frame.depth, frame.intrinsics, frame.timestamp_ns,
                              frame.index)
            w = record["weights"]
            brows = max(w[n] for n in ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R"))
            row = views.make(black, record, [])["side_by_side"]
            row = cv2.resize(row, (row.shape[1] // 2, row.shape[0] // 2), interpolation=cv2.INTER_AREA)
            for k, text in enumerate((f"{clip} frame {frame.index}: {wanted[frame.index]}",
                                      f"eyeBlink L {w['eyeBlink_L']:.2f} R {w['eyeBlink_R']:.2f}",
                                      f"brows {brows:.2f}  jawOpen {w['jawOpen']:.2f}")):
                cv2.putText(row, text, (6, 16 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                            cv2.LINE_AA)
            pictures.append(row)
        if frame.index == max(wanted):
            break
    save_png(path, np.concatenate(pictures, axis=0))
    print(f"{path}: {clip}, frames {', '.join(str(i) for _, i in rows)}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--figure"]:
        figure(Path(sys.argv[2]))
    else:
        main()
