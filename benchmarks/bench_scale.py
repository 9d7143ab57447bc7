"""Big avatars (issue 33): the skin of a held-out ICT person (identity 2, 11.2k vertices) midpoint-subdivided to
44.8k, 178.7k and 714.1k vertices; truth = the same subdivision of that person's own expressions (exact:
subdivision is linear). Per level: the key-shape run's time per stage, its peak memory (in a process of its
own, the resident set's high-water mark from the run's start, which counts the source model and the avatar
already loaded: `loaded`; and, beside it, that of the largest child it forked (`cores.Beside`), which counts the
pages it shares with the parent again) and its mean relative error against the truth, with the proxy
(`Options.proxy`, the default) and, where it fits (up to 200k vertices), the full-resolution solve beside it.

`python bench_scale.py [LEVELS] [--identity I] [--cores N,M]` (default 0,1,2,3, identity 2 and every core; with
several core counts each run is made once with each, one after the other; the ICT identities' own errors differ:
the method scores 0.007-0.050 at 11.2k across identities 0-9).
"""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import machine, private_cache

FULL_UP_TO = 200_000


def run(folder: Path, level: int, proxy: bool, cores: int | None = None) -> dict:
    """One key-shape run in a child process; its report, peak memory and error against the truth."""
    script = f"""
import json, resource, sys, time
import numpy as np
from rgbd_retarget.keyshapes.files.model_io import load_model
from rgbd_retarget.keyshapes.method.pipeline import Options, Source, generate
from rgbd_retarget.keyshapes.source.ict import load_ict
from rgbd_retarget.app.data import ict_dir
source = Source(load_ict(ict_dir())).prepare()
avatar = load_model({str(folder / f"level{level}.npz")!r})
avatar.deltas, avatar.names = np.zeros((0, avatar.n_vertices, 3)), []
def status(key):
    return next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith(key))
before = status("VmRSS:")
open("/proc/self/clear_refs", "w").write("5")  # the high-water mark from here: the run's, not the loading's
t = time.perf_counter()
rig, report = generate(avatar, source, Options(proxy={None if not proxy else 40_000}, cores={cores}))
seconds = time.perf_counter() - t
peak = status("VmHWM:")
forked = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # kB: the largest forked helper's
np.save({str(folder / "rig.npy")!r}, rig.deltas.astype(np.float32))
print(json.dumps({{"seconds": seconds, "peak_gb": peak / 2**20, "before_gb": before / 2**20,
                  "forked_gb": forked / 2**20,
                  "timings": report["timings_s"], "per_shape_ms": report["per_shape_ms"],
                  "proxy": report["avatar"]["proxy_vertices"]}}))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    if done.returncode:
        return {"error": done.stderr.strip().splitlines()[-1]}
    out = json.loads(done.stdout.strip().splitlines()[-1])
    truth = np.load(folder / f"truth{level}.npy", mmap_mode="r")
    rig = np.load(folder / "rig.npy", mmap_mode="r")
    errors, movers = [], []
    for i in range(len(truth)):  # a shape at a time: the truth and the rig are a gigabyte each at 714k
        t, r = np.asarray(truth[i], np.float64), np.asarray(rig[i], np.float64)
        norm = np.linalg.norm(t)
        movers.append(np.abs(t).max() >= 1e-6)
        errors.append(np.linalg.norm(r - t) / max(norm, 1e-30))
    out["error"] = float(np.mean(np.array(errors)[np.array(movers)]))
    return out


def main() -> None:
    private_cache()
    print(machine())
    import trimesh

    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.files.model_io import save_model
    from rgbd_retarget.keyshapes.method.pipeline import landmarks_on
    from rgbd_retarget.keyshapes.model import BlendshapeModel
    from rgbd_retarget.keyshapes.source.ict import load_ict
    from rgbd_retarget.keyshapes.truth.groundtruth import identity_skin

    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("levels", nargs="?", default="0,1,2,3", help="subdivision levels, comma-separated")
    parser.add_argument("--identity", type=int, default=2, help="the ICT identity whose skin is subdivided")
    parser.add_argument("--cores", default=None,
                        help="Options.cores, comma-separated: processes a run may use (default every core; 1: one)")
    args = parser.parse_args()
    levels = [int(a) for a in args.levels.split(",")]
    ict = load_ict(ict_dir())
    cores = [None] if args.cores is None else [int(c) for c in args.cores.split(",")]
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
                save_model(folder / f"level{level}.npz", BlendshapeModel(v, f, landmarks=landmarks_on(v, f, points)))
                np.save(folder / f"truth{level}.npy", d)
        del d
        for level in levels:
            n = len(np.load(folder / f"truth{level}.npy", mmap_mode="r")[0])
            for proxy, c in ((p, c) for p in (True, False) for c in cores):
                if not proxy and n > FULL_UP_TO:
                    continue
                r = run(folder, level, proxy, c)
                way = f"{'proxy' if proxy else 'full '}" + ("" if c is None else f", {c} core{'s' * (c > 1)}")
                if "seconds" not in r:
                    print(f"{n:>8} vertices {way}: {r['error']}")
                    continue
                stages = ", ".join(f"{k} {v:.2f}" for k, v in r["timings"].items())
                print(f"{n:>8} vertices {way}: whole run {r['seconds']:.1f} s, peak "
                      f"{r['peak_gb']:.2f} GB (loaded {r['before_gb']:.2f}; forked helper {r['forked_gb']:.2f}), error "
                      f"{r['error']:.4f}, {r['per_shape_ms']:.1f} ms a shape; {stages}", flush=True)


if __name__ == "__main__":
    main()
