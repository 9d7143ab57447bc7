"""`retarget track CLIP` in one process against two (`TrackerProcess`: a frame's landmarks found while the one
before is fitted), on real clips, the two ways alternated in one run. Per clip and way: the median over the
runs of the start (the source model and landmark model loaded, the processes started), of the milliseconds a
frame once tracking, and of the whole command's wall time; then the ratio of the frame times and the clip length
from which two processes finish first (their extra start over what each frame saves), which `PROCESSES_FROM`
in `app/sessions/verbs.py` is set from.

    python benchmarks/bench_track.py [--runs 3] [CLIP ...]   (default: lp_d3.mp4 WolfgangLanger_Pexels.mp4 bbaf2n.mpg)
"""

import argparse
import contextlib
import io
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import machine, private_cache

private_cache()
print(machine())
from rgbd_retarget.app import cli  # noqa: E402
from rgbd_retarget.app.data import data_dir  # noqa: E402
from rgbd_retarget.app.sessions import verbs  # noqa: E402

SAID = re.compile(r"(\d+) of (\d+) frames tracked, ([\d.]+) ms a frame \(([\d.]+) s to start")


def track(clip: Path, two: bool, out: Path) -> dict:
    verbs.PROCESSES_FROM = 0 if two else 10**9
    said = io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(said):
        assert cli.main(["track", str(clip), "-o", str(out)]) == 0
    wall = time.perf_counter() - t
    m = SAID.search(said.getvalue())
    assert m and ("two cores" in said.getvalue()) == two, said.getvalue()
    return {"frames": int(m[2]), "tracked": int(m[1]), "ms": float(m[3]), "start": float(m[4]), "wall": wall}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("clips", nargs="*", default=["lp_d3.mp4", "WolfgangLanger_Pexels.mp4", "bbaf2n.mpg"])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.clips:
            clip = data_dir() / "real" / name
            runs = {False: [], True: []}
            for _ in range(args.runs):
                for two in (False, True):
                    runs[two].append(track(clip, two, Path(tmp) / "t.jsonl"))
            med = {two: {k: float(np.median([r[k] for r in rs])) for k in ("ms", "start", "wall")}
                   for two, rs in runs.items()}
            for two in (False, True):
                m = med[two]
                print(f"{name} ({'two processes' if two else 'one process'}): {runs[two][0]['tracked']} of "
                      f"{runs[two][0]['frames']} frames tracked; start {m['start']:.2f} s, {m['ms']:.1f} ms a frame, "
                      f"the command {m['wall']:.1f} s (medians of {args.runs})", flush=True)
            saved = med[False]["ms"] - med[True]["ms"]
            extra = med[True]["start"] - med[False]["start"]
            from_frames = f"{max(extra, 0.0) / saved * 1000:.0f} frames on" if saved > 0 else "never"
            print(f"{name}: two processes' frame time {med[True]['ms'] / med[False]['ms']:.2f} of one's; they finish "
                  f"first from {from_frames}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
