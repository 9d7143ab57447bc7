"""`retarget track CLIP` in one process against two (`--processes 1|2`; two: a frame's landmarks found while the
one before is fitted), on real clips, each run a fresh command as a user runs it, the two ways alternated in one
run. Per clip and way, the medians over the runs of: the start the command reports (the source model and the
landmark model loaded, the processes started), its milliseconds a frame while tracking, and the command's whole
wall time (Python's start and imports included), and the time of the frame where the calibration second ends
(the user's model made and taken up); then the ratio of the frame times and the clip length from
which two processes finish first (their extra start over what each frame saves), which `PROCESSES_FROM` in
`app/sessions/verbs.py` is set from.

    python benchmarks/bench_track.py [--runs 3] [CLIP ...]   (default: lp_d3.mp4 WolfgangLanger_Pexels.mp4 bbaf2n.mpg)
"""

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import machine, private_cache

private_cache()
print(machine())
from rgbd_retarget.app.data import data_dir  # noqa: E402

SAID = re.compile(r"(\d+) of (\d+) frames tracked, ([\d.]+) ms a frame \(([\d.]+) s to start")


def track(clip: Path, processes: str, out: Path) -> dict:
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "rgbd_retarget.app", "track", str(clip), "-o", str(out),
                           "--processes", processes], capture_output=True, text=True)
    wall = time.perf_counter() - t
    m = SAID.search(done.stdout)
    assert done.returncode == 0 and m and ("two cores" in done.stdout) == (processes == "2"), done.stdout + done.stderr
    # the frame where the calibration second ends (the user's model made and taken up): its own time
    calibrated = max(json.loads(line)["timings_ms"].get("calibrate", 0.0) for line in out.read_text().splitlines())
    return {"frames": int(m[2]), "tracked": int(m[1]), "ms": float(m[3]), "start": float(m[4]), "wall": wall,
            "calibrated": calibrated}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("clips", nargs="*", default=["lp_d3.mp4", "WolfgangLanger_Pexels.mp4", "bbaf2n.mpg"])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    ways = {"1": "one process", "2": "two processes"}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.clips:
            clip = data_dir() / "real" / name
            runs = {way: [] for way in ways}
            for _ in range(args.runs):
                for way in ways:
                    runs[way].append(track(clip, way, Path(tmp) / "t.jsonl"))
            med = {way: {k: float(np.median([r[k] for r in rs])) for k in ("ms", "start", "wall", "calibrated")}
                   for way, rs in runs.items()}
            for way, m in med.items():
                best = min(r["ms"] for r in runs[way])
                print(f"{name} ({ways[way]}): {runs[way][0]['tracked']} of {runs[way][0]['frames']} frames tracked; "
                      f"start {m['start']:.1f} s, {m['ms']:.1f} ms a frame (best {best:.1f}), the command "
                      f"{m['wall']:.1f} s, the calibration's last frame {m['calibrated']:.1f} ms (medians of "
                      f"{args.runs})", flush=True)
            saved = med["1"]["ms"] - med["2"]["ms"]
            extra = med["2"]["start"] - med["1"]["start"]
            from_frames = f"{max(extra, 0.0) / saved * 1000:.0f} frames on" if saved > 0 else "never"
            print(f"{name}: two processes' frame time {med['2']['ms'] / med['1']['ms']:.2f} of one's; they finish "
                  f"first from {from_frames}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
