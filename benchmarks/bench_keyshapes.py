"""Key-shape generator speed and memory: a 26,719-vertex avatar, all 57 ICT shapes, on this machine.

Prints per-stage times (median of 3 runs), the per-shape cost after factorisation, peak memory of a fresh
process, and the ratio against re-solving every shape from scratch (what published implementations do).
"""

import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
from common import machine, median_time, private_cache

private_cache()
from rgbd_retarget.app.data import ict_dir  # noqa: E402
from rgbd_retarget.keyshapes.method.cores import available_cores  # noqa: E402
from rgbd_retarget.keyshapes.method.pipeline import Options, Source, generate, landmarks_on  # noqa: E402
from rgbd_retarget.keyshapes.model import BlendshapeModel  # noqa: E402
from rgbd_retarget.keyshapes.source.ict import load_ict  # noqa: E402
from rgbd_retarget.keyshapes.truth.variants import skin_avatar  # noqa: E402

N_TARGET = 26719


def make_avatar(source_model):
    """The ICT skin subdivided then decimated to ~26,719 vertices: one surface, a topology of its own."""
    import open3d as o3d
    import trimesh

    skin = skin_avatar(source_model)
    v, f = trimesh.remesh.subdivide(skin.neutral, skin.faces)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    mesh = mesh.simplify_quadric_decimation(2 * N_TARGET - 2)
    mesh.remove_unreferenced_vertices()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles).astype(np.int64)
    return BlendshapeModel(v, f, landmarks=landmarks_on(v, f, skin.landmark_positions()))


def child(avatar_file):
    """One whole run in a fresh process, so the peak memory is the pipeline's own (plus loading the source)."""
    from rgbd_retarget.keyshapes.files.model_io import load_npz

    model = load_ict(ict_dir())
    avatar = load_npz(avatar_file)
    t = time.perf_counter()
    generate(avatar, model)
    wall = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    forked = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the largest forked helper's
    print(json.dumps({"wall": wall, "peak_mb": peak / 1024, "forked_mb": forked / 1024}))


def main():
    machine()
    model = load_ict(ict_dir())
    source = Source(model)
    avatar = make_avatar(model)
    print(f"avatar: {avatar.n_vertices} vertices, {len(avatar.faces)} faces; source: {model.n_shapes} shapes, "
          f"{len(source.faces)} skin faces")
    # every core this process may use (the default) and one process, alternated so both see the same machine
    cores = available_cores()
    runs = {cores: [], 1: []}
    for _ in range(3):
        for n in runs:
            t = time.perf_counter()
            _, report = generate(avatar, model, Options(cores=n))  # includes preparing the source, as a user's does
            runs[n].append((time.perf_counter() - t, report))

    def medians(n):
        return (statistics.median(r[0] for r in runs[n]), statistics.median(r[1]["per_shape_ms"] for r in runs[n]))

    wall, per_shape = medians(cores)
    stages = {k: statistics.median(r[1]["timings_s"][k] for r in runs[cores]) for k in runs[cores][0][1]["timings_s"]}
    print(f"whole run        {wall:6.2f} s   (median of 3, {cores} cores; target <= 5 s)")
    for k, v in stages.items():
        print(f"  {k:12s}   {v:6.3f} s")
    print(f"per key shape    {per_shape:6.1f} ms after the factorisation (target <= 20 ms)")
    one_wall, one_shape = medians(1)
    print(f"in one process   {one_wall:6.2f} s whole, {one_shape:.1f} ms a shape (Options(cores=1), alternated with "
          f"the runs above): {cores} cores {one_wall / wall:.2f}x the whole run, {one_shape / per_shape:.2f}x a shape")

    # The published way: assemble and factor the system again for every shape.
    from rgbd_retarget.keyshapes.method.align import align_to_source
    from rgbd_retarget.keyshapes.method.pipeline import correspond
    from rgbd_retarget.keyshapes.method.registration import register
    from rgbd_retarget.keyshapes.method.solver import Factorised, for_a_run
    from rgbd_retarget.keyshapes.method.transfer import Transfer, far_weights

    pts = avatar.landmark_positions()
    sim = align_to_source(avatar.neutral, pts, model.neutral[model.surface], source.landmarks)
    v, aligned = sim.apply(avatar.neutral), sim.apply(pts)
    lmat = avatar.landmarks.matrix(avatar.faces, avatar.n_vertices)
    reg = register(v, avatar.faces, lmat, source.landmarks, source.surface, source.length)
    t_corr, (g, targets, motion) = median_time(
        lambda: correspond(v, avatar.faces, reg, avatar.landmarks.face, aligned, source, Options()), 3)
    anchor = far_weights(v, aligned)

    def resolve(i):
        tr = Transfer(g, avatar.faces, lmat, targets, source.length, anchor=anchor)
        return tr.factor.solve(tr.rhs(slice(i, i + 1), motion))

    t_resolve, _ = median_time(lambda: resolve(model.index("jawOpen")), 3)
    tr = Transfer(g, avatar.faces, lmat, targets, source.length, anchor=anchor)
    t_batched, _ = median_time(lambda: tr.solve(motion), 3)
    print(f"correspondence   {1000 * t_corr:6.1f} ms: closest valid points, local maps, part maps (median of 3)")
    print(f"re-solve one shape from scratch   {1000 * t_resolve:7.1f} ms  (x57 = {57 * t_resolve:.1f} s)")
    print(f"batched, per shape                {1000 * t_batched / 57:7.1f} ms  "
          f"-> {t_resolve / (t_batched / 57):.0f}x faster per shape")

    # The registration's rounds share one pattern: on a system this size QDLDL orders it once
    # (solver.for_a_run), against ordering and factorising each new matrix afresh with cholespy.
    from rgbd_retarget.keyshapes.method import registration

    def run_register():
        return register(v, avatar.faces, lmat, source.landmarks, source.surface, source.length)

    t_kept, reg_kept = median_time(run_register, 3)
    registration.solver.for_a_run = Factorised
    t_afresh, reg_afresh = median_time(run_register, 3)
    registration.solver.for_a_run = for_a_run
    print(f"registration: ordering kept (QDLDL) {t_kept:.2f} s / each round afresh (cholespy) {t_afresh:.2f} s "
          f"({t_afresh / t_kept:.2f}x); largest difference {np.abs(reg_kept - reg_afresh).max():.1e}")

    # The solver: CHOLMOD (keyshapes/method/solver.py) beside SciPy's SuperLU in Cholesky mode, same matrix, 24 columns.
    import scipy.sparse.linalg as spla

    rhs = tr.rhs(slice(0, 8), motion)
    t_fc, chol = median_time(lambda: Factorised(tr.matrix), 3)
    t_fs, lu = median_time(lambda: spla.splu(tr.matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                             options={"SymmetricMode": True}), 3)
    t_sc, x_c = median_time(lambda: chol.solve(rhs), 5)
    t_ss, x_s = median_time(lambda: lu.solve(rhs), 5)
    print(f"solver, {tr.n:,} unknowns: CHOLMOD factors in {t_fc:.2f} s, solves 24 columns in {1000 * t_sc:.1f} ms; "
          f"SuperLU {t_fs:.2f} s, {1000 * t_ss:.1f} ms ({t_ss / t_sc:.1f}x slower solves); "
          f"largest difference {np.abs(x_c - x_s).max():.1e}")
    from rgbd_retarget.keyshapes.files.model_io import save_npz

    avatar_file = f"{os.environ['RETARGET_CACHE']}/avatar.npz"
    save_npz(avatar_file, avatar)
    out = subprocess.run([sys.executable, __file__, "--child", avatar_file], capture_output=True, text=True,
                         check=True)
    mem = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"peak memory      {mem['peak_mb']:6.0f} MB resident (high-water mark of a fresh process that imports, "
          f"loads the source and runs once; target <= 2048 MB); its largest forked helper {mem['forked_mb']:.0f} MB "
          f"(pages shared with it counted in both)")


if __name__ == "__main__":
    child(sys.argv[2]) if "--child" in sys.argv else main()
