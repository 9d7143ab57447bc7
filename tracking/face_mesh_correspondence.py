"""Makes `face_mesh_51.json`: each of the source model's 51 landmarks as an affine combination of a few of
MediaPipe's 478 points, learnt where the truth is known.

The synthetic performer (ICT identities the benchmarks do not score, performances they do not play, filmed as a
webcam does) is run through the Face Landmarker; in every frame where it finds the face, the model's true
landmarks are projected into the image (`evaluation.true_landmarks`). Each landmark takes the `k` points nearest
it (median image distance over the frames) and the weights, summing to 1, that put their combination on it in
the least-squares sense over all frames: a lid point follows the lids as MediaPipe sees them, turned and
blinking. Run: `RETARGET_DATA=... python -m rgbd_retarget.tracking.face_mesh_correspondence` (a few minutes);
it prints each landmark's residual.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from rgbd_retarget.keyshapes.atomic import atomic_path

from .face_mesh import CORRESPONDENCE, FaceMesh

IDENTITIES = (2, 3, 4, 6)  # the benchmarks score the template and identity 0
SEEDS = (1, 2, 3)  # bench_webcam and bench_gaze play 5, 9, 13, 17
NEAREST = 6
IRIS_FIRST = 468  # MediaPipe's points from here on are the irises'


def collect(model_path, ict_dir, frames: int = 150):
    """(MediaPipe's points `(n,478,2)`, the true landmarks `(n,51,2)`) over the training performances."""
    from rgbd_retarget.keyshapes.source.ict import load_ict, with_identity

    from .capture.synthetic import Synthetic, WebcamLook
    from .evaluation import true_landmarks

    template = load_ict(ict_dir)
    meshes, truths = [], []
    for identity in IDENTITIES:
        performer = with_identity(template, ict_dir, identity)
        for seed in SEEDS:
            mesh = FaceMesh(model_path)  # one per performance: it follows the face from frame to frame
            for frame, truth in Synthetic(performer, frames=frames, seed=seed, webcam=WebcamLook()):
                found = mesh.observe(frame.color, frame.timestamp_ns)
                if found is not None:
                    meshes.append(found[0])
                    truths.append(true_landmarks(performer, frame, truth))
            mesh.close()
            print(f"identity {identity}, performance {seed}: {len(meshes)} frames so far", file=sys.stderr)
    return np.array(meshes), np.array(truths)


def fit(meshes: np.ndarray, truths: np.ndarray, nearest: int = NEAREST):
    """Per landmark (indices `(nearest,)`, weights summing to 1, RMS residual in pixels). The weights are
    convex (non-negative): free ones over nearly collinear neighbours reach ±30 and multiply MediaPipe's
    noise on a real face by as much, for a fraction of a pixel here. The irises are no one's neighbours: they
    follow the gaze, which no landmark does."""
    from scipy.optimize import nnls

    out = []
    candidates = np.arange(IRIS_FIRST)
    for j in range(truths.shape[1]):
        far = np.median(np.linalg.norm(meshes[:, candidates] - truths[:, j : j + 1], axis=2), axis=0)
        idx = candidates[np.argsort(far)[:nearest]]
        p = meshes[:, idx]  # (n,k,2)
        # the weights' sum held to 1 by a row that outweighs the rest
        a = np.vstack([p.transpose(0, 2, 1).reshape(-1, nearest), np.full((1, nearest), 1e4)])
        w, _ = nnls(a, np.r_[truths[:, j].ravel(), 1e4])
        w /= w.sum()
        residual = float(np.sqrt(((np.einsum("nkc,k->nc", p, w) - truths[:, j]) ** 2).sum(axis=1).mean()))
        out.append((idx.tolist(), w.round(6).tolist(), residual))
    return out


def main() -> None:
    data = Path(os.environ.get("RETARGET_DATA", "."))
    cache = Path(os.environ.get("FACE_MESH_FRAMES", "/nonexistent"))
    if cache.is_file():  # the collected frames kept from an earlier run (only to try other fits)
        meshes, truths = np.load(cache)["meshes"], np.load(cache)["truths"]
    else:
        meshes, truths = collect(data / "models" / "mediapipe" / "face_landmarker.task",
                                 data / "source" / "ict-facekit")
        if cache.parent.is_dir():
            np.savez(cache, meshes=meshes, truths=truths)
    rows = fit(meshes, truths)
    for j, (idx, w, residual) in enumerate(rows):
        print(f"landmark {j:2d} (dlib {j + 17}): points {idx} weights {np.round(w, 2).tolist()} RMS {residual:.2f} px")
    out = {"about": __doc__.split("\n\n")[0], "frames": len(meshes), "nearest": NEAREST,
            "landmarks": [[idx, w] for idx, w, _ in rows], "rms_px": [round(r, 3) for _, _, r in rows]}
    with atomic_path(CORRESPONDENCE) as tmp:
        tmp.write_text(json.dumps(out) + "\n")
    print(f"{CORRESPONDENCE}: {len(meshes)} frames, median RMS {np.median([r for *_, r in rows]):.2f} px")


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    main()
