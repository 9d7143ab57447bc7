"""Replay of a 640x480 recording through tracker and renderer, headless: frames tracked and shown a second of
the recording, end-to-end latency and the stage that bounds it, and the video's length against the recording's.
Played as `retarget replay` plays it (at its own timestamps like a camera, stale frames dropped; dlib's points, and
MediaPipe's once, as the CLI's verbs find them), and every
frame; with the meshes a CPU rasteriser gets by default (`--lod auto`: reduced on llvmpipe) beside the full
meshes (the configuration before render/lod.py), and under a CPU load on every core (a machine about 2x
slower). Each run prints the summary line `retarget replay` prints; then `retarget replay` itself runs the
same recording and rig into the avatar's video (with and without the load), so the two stand side by side.
What a repeated video frame costs the encoder, beside a new one, comes first.

    python benchmarks/bench_session.py [--seconds 5]

Before and after those runs, the same recording through the code of `THEN` (issue 18's "today's configuration"
when it was filed: its tracker, meshes and session, from a git worktree, driven by `session_then.py`), so its
work a frame stands beside the current code's in the same run.
"""

import argparse
import contextlib
import json
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from common import machine, median_time, private_cache, tracker_alone, tracker_stages

private_cache()
from rgbd_retarget.app.data import face_landmarker_model  # noqa: E402
from rgbd_retarget.app.sessions.demo import demo_avatar  # noqa: E402
from rgbd_retarget.app.sessions.outputs import VideoOutput  # noqa: E402
from rgbd_retarget.app.sessions.session import Session, Views  # noqa: E402
from rgbd_retarget.app.sources import load_source  # noqa: E402
from rgbd_retarget.keyshapes.files.model_io import save_model  # noqa: E402
from rgbd_retarget.keyshapes.method.pipeline import generate  # noqa: E402
from rgbd_retarget.render.context import headless_context  # noqa: E402
from rgbd_retarget.tracking.capture.recording import Recording  # noqa: E402
from rgbd_retarget.tracking.capture.sources import open_replay  # noqa: E402
from rgbd_retarget.tracking.capture.synthetic import Synthetic, write_synthetic  # noqa: E402
from rgbd_retarget.tracking.process import TrackerProcess  # noqa: E402
from rgbd_retarget.tracking.tracker import Tracker  # noqa: E402

HERE = Path(__file__).resolve().parent
THEN = "cd22a50"  # main when issue 18 was filed (2026-12-12 evening)


def then(rec: Path, root: Path) -> dict | None:
    """`THEN`'s paced runs of `rec` into the side-by-side and the avatar's video (`session_then.py`): per picture
    its frames out, rate, latency and stages' medians; None, with a line saying why, where git or the revision
    is not at hand (a copy without history) or its run ends without its JSON line."""
    tree = root / "then"
    try:
        if not tree.exists():
            subprocess.run(["git", "-C", str(HERE.parent), "worktree", "add", "--detach", str(tree), THEN],
                           check=True, capture_output=True, text=True)
        env = dict(os.environ, PYTHONPATH=str(tree), RETARGET_CACHE=tempfile.mkdtemp(prefix="retarget-then-"))
        done = subprocess.run([sys.executable, str(HERE / "session_then.py"), str(rec), "side_by_side,avatar"],
                              cwd=tree, env=env, check=True, capture_output=True, text=True)
        return json.loads(done.stdout.strip().splitlines()[-1])
    except (OSError, subprocess.CalledProcessError, ValueError, IndexError) as exc:
        print(f"{THEN}: not run ({(getattr(exc, 'stderr', '') or str(exc)).strip().splitlines()[-1][:160]})")
        return None


def forget(root: Path) -> None:
    """Remove `then`'s worktree from the repository's list as well as from disk."""
    if (root / "then").exists():
        subprocess.run(["git", "-C", str(HERE.parent), "worktree", "remove", "--force", str(root / "then")],
                       capture_output=True)


def _burn(stop):
    while not stop.is_set():
        sum(i * i for i in range(10_000))


class Load:
    """One busy process per core beside the session: each stage then gets about half a core's time."""

    def __enter__(self):
        self.stop = multiprocessing.Event()
        self.procs = [multiprocessing.Process(target=_burn, args=(self.stop,), daemon=True)
                      for _ in range(os.cpu_count() or 1)]
        for p in self.procs:
            p.start()

    def __exit__(self, *exc):
        self.stop.set()
        for p in self.procs:
            p.join()


def repeat_cost() -> None:
    """The encoder's time for a 1600x480 side-by-side frame (mp4v), a new picture beside the same one again (a
    dropped frame's repeat)."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (480, 1600, 3), dtype=np.uint8), (31, 31), 0)
    pictures = [np.roll(base, 3 * i, axis=1) for i in range(30)]
    writer = cv2.VideoWriter(tempfile.mktemp(suffix=".mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (1600, 480))
    new, _ = median_time(lambda: [writer.write(p) for p in pictures], 5)
    again, _ = median_time(lambda: [writer.write(pictures[0]) for _ in pictures], 5)
    writer.release()
    print(f"encoding a 1600x480 frame: new picture {1000 * new / 30:.2f} ms, repeated {1000 * again / 30:.2f} ms "
          f"({again / new:.2f}x)")


def cli_replay(rec: Path, rig: Path, out: Path, loaded: bool) -> None:
    """`retarget replay REC --rig RIG --avatar-video OUT --no-calibrate` (the tracker as the runs above have it), as
    a user runs it; its summary lines."""
    with Load() if loaded else contextlib.nullcontext():
        done = subprocess.run([sys.executable, "-m", "rgbd_retarget.app", "replay", str(rec), "--rig", str(rig), "--avatar-video",
                               str(out), "--no-calibrate"], cwd=HERE.parent, capture_output=True, text=True, check=True)
    label = "cli avatar" + (", loaded" if loaded else "")
    for line in done.stdout.splitlines():
        if line.startswith(("done:", str(out))):
            print(f"{label:16s} {line}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="the recording's length (default 5 s)")
    args = parser.parse_args()
    machine()  # here, not at import: the tracker process imports this module again
    repeat_cost()
    N = int(round(30 * args.seconds))
    source = load_source()
    rig, _ = generate(demo_avatar(source), source)
    root = Path(tempfile.mkdtemp(prefix="retarget-bench-session-"))
    write_synthetic(root / "rec", Synthetic(source, frames=N, seed=11))
    ctx = headless_context()
    print(f"the tracker alone, every frame one after another (as retarget track), median ms: "
          f"{tracker_stages(tracker_alone(root / 'rec', source))}")
    paced, whole = (lambda: open_replay(root / "rec")), (lambda: open_replay(root / "rec", every_frame=True))
    runs = [("paced, full", paced, False, "process", "side_by_side", "full", False),
            ("paced", paced, False, "process", "side_by_side", "auto", False),
            ("paced, mediapipe", paced, False, "process", "side_by_side", "auto", False),
            ("every frame", whole, True, "process", "side_by_side", "auto", False),
            ("paced, thread", paced, False, "thread", "side_by_side", "auto", False),
            ("avatar, full", paced, False, "process", "avatar", "full", False),
            ("avatar", paced, False, "process", "avatar", "auto", False),
            ("every, avatar", whole, True, "process", "avatar", "auto", False),
            ("avatar, loaded", paced, False, "process", "avatar", "auto", True),
            ("paced, loaded", paced, False, "process", "side_by_side", "auto", True)]
    print(f"side-by-side MP4 (camera | source-model fit | avatar) or the avatar's MP4 alone; meshes: "
          f"{Views(ctx, source, rig, Recording(root / 'rec').intrinsics).detail} by default here")
    thens = [then(root / "rec", root)]
    work, summed = {}, {}
    for label, frames, every, where, picture, lod, loaded in runs:
        src = frames()
        views = Views(ctx, source, rig, src.intrinsics, lod=lod)
        # the library's Tracker finds dlib's points unless told; the CLI's verbs, MediaPipe's
        points = {"detector": face_landmarker_model()} if "mediapipe" in label else {}
        tracker = TrackerProcess(source, **points) if where == "process" else Tracker(source)
        if where == "thread":
            tracker.prepare()  # as the process does before it says it is ready
        output = VideoOutput(root / "out.mp4", picture=picture)
        with Load() if loaded else contextlib.nullcontext():
            stats = Session(src, tracker, [output], views, every_frame=every, report=None).run()
        if where == "process":
            tracker.close()
        s = stats.summary()
        bound = max(s["stages"], key=lambda k: s["stages"][k]["median_ms"])
        # the work a frame: the main process's stages, and the tracker's own time (landmarks, pupils, fit) rather
        # than its stage, which with two frames in flight is the wait from hand-over to record; stages summed too
        summed[label] = sum(v["median_ms"] for v in s["stages"].values())
        work[label] = summed[label] - s["stages"]["track"]["median_ms"] + s["tracker_ms"].get("total", 0.0)
        print(f"{label:16s} {stats.line()}")
        print(" " * 17 + f"video {output.timeline.seconds(output.count):.2f} s of the recording's {s['source_s']:.2f} s "
              f"({output.count} frames, {output.repeated} repeated); work a frame {work[label]:.1f} ms (stages summed "
              f"{summed[label]:.1f} ms); bound by {bound}")
        print(" " * 17 + f"inside the tracker in this session, median ms: {tracker_stages(s['tracker_ms'])}")
    print(f"work a frame, default / full meshes: side by side {work['paced'] / work['paced, full']:.2f}x, "
          f"avatar alone {work['avatar'] / work['avatar, full']:.2f}x (stages summed: "
          f"{summed['paced'] / summed['paced, full']:.2f}x, {summed['avatar'] / summed['avatar, full']:.2f}x; "
          f"target <= 0.5x)")
    save_model(root / "rig.glb", rig)
    for loaded in (False, True):
        cli_replay(root / "rec", root / "rig.glb", root / "cli.mp4", loaded)
    thens.append(then(root / "rec", root))
    forget(root)
    for k, old in enumerate(thens):
        if old is None:
            continue
        side, alone = (sum(old[p]["stages"].values()) for p in ("side_by_side", "avatar"))
        print(f"{THEN} {'before' if k == 0 else 'after'} the runs above, paced: side by side {old['side_by_side']['out']}"
              f"/{N} frames at {old['side_by_side']['fps']:.1f} fps, latency {old['side_by_side']['latency']:.0f} ms, "
              f"work a frame {side:.1f} ms; avatar's video {old['avatar']['out']}/{N} at {old['avatar']['fps']:.1f} "
              f"fps, {old['avatar']['latency']:.0f} ms, {alone:.1f} ms")
        print(f"  work a frame, current default / {THEN}: side by side {work['paced'] / side:.2f}x, avatar alone "
              f"{work['avatar'] / alone:.2f}x (target <= 0.5x)")
    shutil.rmtree(root)


if __name__ == "__main__":  # the tracker process re-imports this module
    main()
