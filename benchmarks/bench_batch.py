"""`retarget batch` on this machine: 16 avatars (the three samples with their landmark files, the ICT skin and
two other ICT identities remeshed to 1/3 under several warps), the pipeline called directly one after another,
then through a local Ray with 1 worker and with 2. Prints the speed-up, the per-avatar overhead Ray adds over the
direct calls, one worker's peak memory, and what that projects to for 10,000 avatars on 100 nodes.
"""

import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the direct calls on one core, as a Ray worker runs them

import trimesh  # noqa: E402
from common import machine, private_cache  # noqa: E402

private_cache()
machine()
from app.batch import Item, generate_one, run  # noqa: E402
from app.data import avatar_path, ict_dir  # noqa: E402
from keyshapes.groundtruth import case, identity_skin  # noqa: E402
from keyshapes.ict import load_ict  # noqa: E402
from keyshapes.landmarks import save_landmarks  # noqa: E402
from keyshapes.pipeline import Source  # noqa: E402

HERE = Path(__file__).resolve().parents[1]


def catalogue(model, folder: Path) -> list:
    items = [Item(avatar_path(n), HERE / "tests" / "landmarks" / f"{n}.json", folder / "out" / f"{n}.glb")
             for n in ("goathead", "demosthenes", "nefertiti")]
    plans = [(None, [None, "cartoon", "squashed", "muzzle", "muzzle_side_eyes"])]
    plans += [(i, [None, "cartoon", "muzzle", "squashed"]) for i in (1, 2)]
    from keyshapes.variants import skin_avatar

    for identity, warps in plans:
        skin = skin_avatar(model) if identity is None else identity_skin(model, ict_dir(), identity)
        for warp in warps:
            c = case(skin, warp, 1 / 3)
            name = f"ict{identity if identity is not None else ''}-{warp or 'none'}"
            trimesh.Trimesh(c.avatar.neutral, c.avatar.faces, process=False).export(folder / f"{name}.obj")
            save_landmarks(folder / f"{name}.json", c.avatar.landmarks)
            items.append(Item(folder / f"{name}.obj", folder / f"{name}.json", folder / "out" / f"{name}.glb"))
    return items[:16]


def fresh(items, tag):
    return [Item(i.avatar, i.landmarks, i.output.parent.parent / tag / i.output.name) for i in items]


def main():
    model = load_ict(ict_dir())
    folder = Path(tempfile.mkdtemp(prefix="retarget-batch-"))
    items = catalogue(model, folder)
    n = len(items)
    print(f"{n} avatars, {min(i.avatar.stat().st_size for i in items) // 1024}-"
          f"{max(i.avatar.stat().st_size for i in items) // 1024} KB meshes")

    t = time.perf_counter()
    source = Source(model)
    direct_rows = [generate_one(source, item) for item in fresh(items, "direct")]
    direct = time.perf_counter() - t
    per_avatar = statistics.median(r["seconds"] for r in direct_rows)
    assert all(r["status"] == "done" for r in direct_rows), [r.get("error") for r in direct_rows]
    print(f"direct, one after another      {direct:6.1f} s  ({direct / n:.2f} s an avatar; median "
          f"{per_avatar:.2f} s)")

    walls, busy = {}, {}
    direct_busy = sum(r["seconds"] for r in direct_rows)
    for workers in (1, 2):
        t = time.perf_counter()
        rows = run(fresh(items, f"ray{workers}"), model, workers)
        walls[workers] = time.perf_counter() - t
        assert all(r["status"] == "done" for r in rows), [r.get("error") for r in rows]
        busy[workers] = sum(r["seconds"] for r in rows)
        print(f"Ray, {workers} worker{'s' if workers > 1 else ' '}                  {walls[workers]:6.1f} s  "
              f"({walls[workers] / n:.2f} s an avatar, Ray's start included); the tasks' own time summed "
              f"{busy[workers]:.1f} s (direct: {direct_busy:.1f} s); worker peak {max(r['peak_mb'] for r in rows)} MB")
    once = walls[1] - busy[1]  # Ray's start, the workers' first imports, the source into the object store
    overhead = (walls[1] - once - direct) / n
    print(f"speed-up, 2 workers over 1     {walls[1] / walls[2]:.2f}x  (the once-a-batch part excluded: "
          f"{(walls[1] - once) / (walls[2] - once):.2f}x; target >= 1.8x)")
    print(f"Ray's overhead                 {once:.1f} s once a batch (start, imports, object store); "
          f"{overhead:+.2f} s = {100 * overhead / (direct / n):+.1f} % of an avatar's time in each task "
          f"(target <= 5 %); two tasks side by side each take {100 * (busy[2] / busy[1] - 1):+.0f} % longer")
    efficiency = (walls[1] - once) / (walls[2] - once) / 2
    start = once
    cores, nodes, avatars = 2, 100, 10_000
    projected = avatars * (direct / n + max(overhead, 0)) / (nodes * cores * efficiency) + start
    print(f"projection: {avatars:,} avatars on {nodes} nodes of {cores} cores like this one, at the measured "
          f"{direct / n:.2f} s an avatar and {efficiency:.0%} of linear scaling: {projected / 60:.1f} min "
          f"(one core: {avatars * direct / n / 3600:.1f} h)")


if __name__ == "__main__":
    main()
