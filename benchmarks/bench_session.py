"""Replay of a 640x480 recording through tracker and renderer, headless: sustained output rate, end-to-end
latency and the stage that bounds it. Paced at 30 fps like a camera (stale frames dropped), and every frame;
with the meshes a CPU rasteriser gets by default (`--lod auto`: reduced on llvmpipe) beside the full meshes
(the configuration before render/lod.py), and under a CPU load on every core (a machine about 2x slower).

Before and after those runs, the same recording through the code of `THEN` (issue 18's "today's configuration"
when it was filed: its tracker, meshes and session, from a git worktree, driven by `session_then.py`), so its
work a frame stands beside the current code's in the same run.
"""

import contextlib
import json
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from common import private_cache, machine

private_cache()
from app.demo import demo_avatar  # noqa: E402
from app.outputs import VideoOutput  # noqa: E402
from app.session import Session, Views  # noqa: E402
from app.sources import load_source  # noqa: E402
from keyshapes.pipeline import generate  # noqa: E402
from render.context import headless_context  # noqa: E402
from tracking.recording import Recording  # noqa: E402
from tracking.sources import Paced  # noqa: E402
from tracking.synthetic import Synthetic, write_synthetic  # noqa: E402
from tracking.process import TrackerProcess  # noqa: E402
from tracking.tracker import Tracker  # noqa: E402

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


def main():
    machine()  # here, not at import: the tracker process imports this module again
    N = 150
    source = load_source()
    rig, _ = generate(demo_avatar(source), source)
    root = Path(tempfile.mkdtemp(prefix="retarget-bench-session-"))
    write_synthetic(root / "rec", Synthetic(source, frames=N, seed=11))
    ctx = headless_context()
    paced, whole = (lambda: Paced(Recording(root / "rec"))), (lambda: Recording(root / "rec"))
    runs = [("paced, full", paced, False, "process", "side_by_side", "full", False),
            ("paced", paced, False, "process", "side_by_side", "auto", False),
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
        tracker = TrackerProcess(source) if where == "process" else Tracker(source)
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
        print(f"{label:16s} out {s['out']}/{s['frames_in']} frames at {s['fps_out']:.1f} fps, dropped {s['dropped']}; "
              f"latency median {s['latency']['median_ms']:.0f} ms, p95 {s['latency']['p95_ms']:.0f} ms; work a frame "
              f"{work[label]:.1f} ms (stages summed {summed[label]:.1f} ms)")
        print(" " * 17 + "stages median/p95 ms: " + ", ".join(f"{k} {v['median_ms']:.1f}/{v['p95_ms']:.1f}"
                                                               for k, v in s["stages"].items()) + f"; bound by {bound}")
        print(" " * 17 + "inside the tracker, median ms: " + ", ".join(f"{k} {v:.1f}" for k, v in s["tracker_ms"].items()))
    print(f"work a frame, default / full meshes: side by side {work['paced'] / work['paced, full']:.2f}x, "
          f"avatar alone {work['avatar'] / work['avatar, full']:.2f}x (stages summed: "
          f"{summed['paced'] / summed['paced, full']:.2f}x, {summed['avatar'] / summed['avatar, full']:.2f}x; "
          f"target <= 0.5x)")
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
