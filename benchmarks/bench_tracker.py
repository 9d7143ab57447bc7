"""Tracker accuracy and speed on a synthetic sequence with known pose and weights (the ICT template as the
performer), with true landmarks + 1.5 px noise and with the detector in the loop. Prints the breakdown."""

import time

import numpy as np
from common import private_cache

private_cache()
from app.data import ict_dir  # noqa: E402
from keyshapes.ict import load_ict  # noqa: E402
from tracking.synthetic import Synthetic  # noqa: E402
from tracking.tracker import Tracker  # noqa: E402

FACE = np.arange(0, 9409)
model = load_ict(ict_dir())
sequence = list(Synthetic(model, frames=240, seed=5))


def run(noise):
    tracker = Tracker(model, face_region=FACE)
    rng = np.random.default_rng(0)
    rows, timings = [], []
    for frame, truth in sequence:
        r, t = np.array(truth["pose"]["R"]), np.array(truth["pose"]["t"])
        wt = model.weight_vector(truth["weights"])
        marks = None
        if noise is not None:
            marks = frame.intrinsics.project(model.landmark_positions(model.evaluate(wt)) @ r.T + t)
            marks = marks + rng.normal(0, noise, marks.shape)
        rec = tracker.track(frame, marks)
        timings.append(rec["timings_ms"])
        if rec["status"] != "tracked":
            continue
        w, rf, tf = model.weight_vector(rec["weights"]), np.array(rec["pose"]["R"]), np.array(rec["pose"]["t"])
        angle = np.degrees(np.arccos(np.clip((np.trace(rf @ r.T) - 1) / 2, -1, 1)))
        rms = np.sqrt((((model.evaluate(w)[FACE] @ rf.T + tf) - (model.evaluate(wt)[FACE] @ r.T + t)) ** 2).sum(1).mean())
        rows.append((w, wt, angle, np.linalg.norm(tf - t), rms))
    w, wt = np.array([x[0] for x in rows]), np.array([x[1] for x in rows])
    corr = {n: np.corrcoef(w[:, model.index(n)], wt[:, model.index(n)])[0, 1] for n in ("eyeBlink_L", "eyeBlink_R", "jawOpen")}
    print(f"  tracked {len(rows)}/{len(sequence)}; weight MAE {np.abs(w - wt).mean():.3f} (target 0.05); "
          + ", ".join(f"{n} r={c:.3f}" for n, c in corr.items()) + " (target 0.95)")
    print(f"  rotation {np.mean([x[2] for x in rows]):.2f} deg (1.5), translation {1000 * np.mean([x[3] for x in rows]):.2f} mm (3), "
          f"vertex RMS {1000 * np.mean([x[4] for x in rows]):.2f} mm (1.5)")
    keys = sorted({k for t in timings for k in t})
    print("  per frame median ms: " + ", ".join(f"{k} {np.median([t.get(k, 0) for t in timings if k in t]):.2f}" for k in keys))


print(f"synthetic sequence: {len(sequence)} frames 640x480, template = performer")
print("true landmarks + 1.5 px noise:")
run(1.5)
print("detector in the loop:")
run(None)
