"""Big avatars (issues 33, 48): the skin of a held-out ICT person (identity 2, 11.2k vertices) midpoint-subdivided to
44.8k, 178.7k and 714.1k vertices, written as the OBJ and landmark file a user brings; truth = the same subdivision of
that person's own expressions (exact: subdivision is linear). Per level:

- `retarget keyshapes` as a user runs it, a fresh interpreter from start to the rig written (NPZ): its wall clock
  (median of `--repeats`), its peak memory (the process's resident high-water mark, as `/usr/bin/time` shows it;
  the helper it forks shares most of its pages), the pipeline's laps from its report, the files' read and write,
  and the rig's mean relative error against the truth;
- beside it, in a process of its own, the pipeline with the face decimated by open3d whole, in one slab (the proxy
  before `slabs.py`) and, where it fits (up to 200k vertices), the full-resolution solve;
- `retarget info` on the OBJ (median of `--repeats`) and what loading it costs step by step (trimesh's parse, the
  face-index check, the clean-up report; median of 3 in this process).

`python bench_scale.py [LEVELS] [--identity I] [--repeats R] [--before DIR]` (default 0,1,2,3, identity 2, 3
repeats; the ICT identities' own errors differ: the method scores 0.007-0.050 at 11.2k across identities 0-9).
`--before DIR`: a checkout of an earlier commit (`git worktree add DIR COMMIT`), whose `retarget keyshapes` and
`retarget info` run in the same run, alternating with this checkout's, for a ratio measured side by side.
"""

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import machine, median_time, private_cache

FULL_UP_TO = 200_000


LAUNCH = """
import atexit, resource, sys
def peak():  # kB: this process's own high-water mark (VmHWM: its rusage would count the benchmark's pages it was
    # forked from), and its forked helpers' (which count the pages they share with it, as /usr/bin/time does)
    own = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
    sys.stderr.write(f"\\npeak {max(own, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)}\\n")
atexit.register(peak)
from rgbd_retarget.app.cli import main
sys.argv[0] = "retarget"
sys.exit(main())
"""


def cli(*args: str, before: Path | None = None) -> tuple[float, float, str]:
    """A `retarget` command in a fresh interpreter (of the checkout `before` where given): wall seconds, its peak
    resident GB, and its stdout."""
    env = dict(os.environ)
    if before is not None:
        env["PYTHONPATH"] = str(package_of(before))
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", LAUNCH, *args], capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - start
    if done.returncode:
        raise RuntimeError(done.stderr.strip().splitlines()[-2])
    peak = int(done.stderr.strip().splitlines()[-1].split()[1])
    return seconds, peak / 2**20, done.stdout


def package_of(checkout: Path) -> Path:
    """A folder whose `rgbd_retarget` is `checkout`'s four folders, to put first on PYTHONPATH: another commit's
    code run beside this one's (`git worktree add DIR COMMIT`)."""
    root = Path(tempfile.mkdtemp(prefix="retarget-before-"))
    (root / "rgbd_retarget").mkdir()
    for name in ("app", "keyshapes", "render", "tracking"):
        (root / "rgbd_retarget" / name).symlink_to(checkout.resolve() / name)
    return root


def error(rig_deltas, truth) -> float:
    """Mean relative error over the shapes that move the skin, a shape at a time (a gigabyte each at 714k)."""
    errors = []
    for i in range(len(truth)):
        t, r = np.asarray(truth[i], np.float64), np.asarray(rig_deltas[i], np.float64)
        norm = np.linalg.norm(t)
        if np.abs(t).max() >= 1e-6:
            errors.append(np.linalg.norm(r - t) / max(norm, 1e-30))
    return float(np.mean(errors))


def in_process(folder: Path, level: int, proxy: bool) -> dict:
    """The pipeline alone in a child process, the face decimated by open3d whole (one slab) or no proxy:
    seconds, laps, the run's own peak (from its start) and error."""
    script = f"""
import json, sys, time
import numpy as np
from rgbd_retarget.keyshapes.files.model_io import load_model
from rgbd_retarget.keyshapes.landmarks import load_landmarks
from rgbd_retarget.keyshapes.method import slabs
from rgbd_retarget.keyshapes.method.pipeline import Options, Source, generate
from rgbd_retarget.keyshapes.source.ict import load_ict
from rgbd_retarget.app.data import ict_dir
slabs.slab_count = lambda faces: 1  # one slab: open3d decimates the face whole, as before its slabs
source = Source(load_ict(ict_dir())).prepare()
avatar = load_model({str(folder / f"level{level}.obj")!r})
avatar.landmarks = load_landmarks({str(folder / f"level{level}.json")!r}, avatar.faces, avatar.n_vertices)
open("/proc/self/clear_refs", "w").write("5")  # the high-water mark from here: the run's, not the loading's
t = time.perf_counter()
rig, report = generate(avatar, source, Options(proxy={40_000 if proxy else None}))
seconds = time.perf_counter() - t
peak = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
np.save({str(folder / "inner.npy")!r}, rig.deltas)
print(json.dumps({{"seconds": seconds, "peak_gb": peak / 2**20, "timings": report["timings_s"]}}))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    if done.returncode:
        return {"failed": done.stderr.strip().splitlines()[-1]}
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out["error"] = error(np.load(folder / "inner.npy", mmap_mode="r"), np.load(folder / f"truth{level}.npy",
                                                                              mmap_mode="r"))
    return out


def laps(timings: dict) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in timings.items())


def loading_steps(path: Path) -> str:
    """What `load_mesh` spends, step by step, median of 3."""
    import trimesh

    from rgbd_retarget.keyshapes.files.mesh_io import check_obj_indices, cleanup_report, load_mesh

    parse, mesh = median_time(lambda: trimesh.load(str(path), process=False, maintain_order=True), 3)
    check, _ = median_time(lambda: check_obj_indices(path), 3)
    report, _ = median_time(lambda: cleanup_report(np.asarray(mesh.vertices), np.asarray(mesh.faces)), 3)
    whole, _ = median_time(lambda: load_mesh(path), 3)
    return (f"load_mesh {whole:.2f} s: trimesh's parse {parse:.2f}, face-index check {check:.2f}, "
            f"clean-up report {report:.2f}")


def main() -> None:
    private_cache()
    print(machine())
    import argparse

    import trimesh

    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.landmarks import save_landmarks
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on
    from rgbd_retarget.keyshapes.source.ict import load_ict
    from rgbd_retarget.keyshapes.truth.groundtruth import identity_skin

    parser = argparse.ArgumentParser()
    parser.add_argument("levels", nargs="?", default="0,1,2,3", help="subdivision levels, comma-separated")
    parser.add_argument("--identity", type=int, default=2, help="the ICT identity whose skin is subdivided")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each command (the median is shown)")
    parser.add_argument("--before", type=Path, help="a checkout of an earlier commit (git worktree add DIR COMMIT): "
                        "its keyshapes and info timed in the same run, alternating with this one's")
    args = parser.parse_args()
    levels = [int(a) for a in args.levels.split(",")]
    ict = load_ict(ict_dir())
    print(f"ICT identity {args.identity}")
    skin = identity_skin(ict, ict_dir(), args.identity)
    points = skin.landmark_positions()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        v, f, d = skin.neutral, skin.faces, skin.deltas
        for level in range(max(levels) + 1):
            if level:
                flat = np.moveaxis(d, 0, 1).reshape(len(v), -1)
                v, f, attributes = trimesh.remesh.subdivide(v, f, vertex_attributes={"d": flat})
                d = np.ascontiguousarray(np.moveaxis(attributes["d"].reshape(len(v), -1, 3), 1, 0))
            if level in levels:
                trimesh.Trimesh(v, f, process=False).export(folder / f"level{level}.obj")
                save_landmarks(folder / f"level{level}.json", landmarks_on(v, f, points))
                np.save(folder / f"truth{level}.npy", d)
        del d
        for level in levels:
            obj, marks = folder / f"level{level}.obj", folder / f"level{level}.json"
            truth = np.load(folder / f"truth{level}.npy", mmap_mode="r")
            n = truth.shape[1]
            runs, earlier = [], []
            keyshapes = ("keyshapes", str(obj), "--landmarks", str(marks), "-o", str(folder / "rig.npz"))
            for _ in range(args.repeats):
                if args.before:
                    earlier.append(cli(*keyshapes, before=args.before)[:2])
                seconds, peak, _ = cli(*keyshapes, "--report", str(folder / "report.json"))
                runs.append((seconds, peak, json.loads((folder / "report.json").read_text())))
            if earlier:
                print(f"{n:>8} vertices, retarget keyshapes of {args.before} (whole process, median of "
                      f"{len(earlier)}, alternating with this checkout's): {statistics.median(e[0] for e in earlier):.1f}"
                      f" s, peak {max(e[1] for e in earlier):.2f} GB", flush=True)
            report = runs[-1][2]
            with np.load(folder / "rig.npz") as z:
                deltas = z["deltas"]
            timings = {k: statistics.median(r[2]["timings_s"][k] for r in runs) for k in report["timings_s"]}
            files = {k: statistics.median(r[2]["files_s"][k] for r in runs) for k in report["files_s"]}
            print(f"{n:>8} vertices, retarget keyshapes (whole process, median of {len(runs)}): "
                  f"{statistics.median(r[0] for r in runs):.1f} s, peak {max(r[1] for r in runs):.2f} GB, error "
                  f"{error(deltas, truth):.4f}, rig {(folder / 'rig.npz').stat().st_size / 2**20:.0f} MB "
                  f"({deltas.dtype}); pipeline {sum(timings.values()):.1f} s ({laps(timings)}); files read "
                  f"{files['read']:.2f} s, written {files['write']:.2f} s", flush=True)
            del deltas
            for proxy in (True, False):
                if proxy and n <= 40_000 or not proxy and n > FULL_UP_TO:
                    continue
                r = in_process(folder, level, proxy)
                way = "the face by open3d whole" if proxy else "full resolution"
                if "failed" in r:
                    print(f"{n:>8} vertices, {way}: {r['failed']}")
                    continue
                print(f"{n:>8} vertices, {way} (pipeline in a process of its own, one run): {r['seconds']:.1f} s, "
                      f"peak {r['peak_gb']:.2f} GB from its start, error {r['error']:.4f}; {laps(r['timings'])}",
                      flush=True)
            info, info_before = [], []
            for _ in range(args.repeats):
                if args.before:
                    info_before.append(cli("info", str(obj), before=args.before)[0])
                info.append(cli("info", str(obj))[0])
            print(f"{n:>8} vertices, retarget info: {statistics.median(info):.2f} s (median of {len(info)}"
                  + (f"; {args.before}'s {statistics.median(info_before):.2f} s" if info_before else "") + "); "
                  + loading_steps(obj), flush=True)


if __name__ == "__main__":
    main()
