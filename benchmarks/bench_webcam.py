"""Webcam sessions (issue 31): bench_gaze's eight performances (the template and ICT identity 0, seeds 5, 9, 13,
17; 240 frames, scored after the calibration second) tracked three ways with the detector in the loop,
calibration on and the disc pupil finder:

- `RGB-D`: as the depth camera films them (`Synthetic`);
- `no depth`: the same frames with every depth image zeroed (what the depth terms are worth);
- `webcam`: the same performance filmed as a webcam does (`WebcamLook`: colour only, sensor noise, MJPG, a
  frame-long exposure's blur, auto-exposure drift, timing jitter): what the image costs on top.

Per performance and way (a weight the tracker never moves counts r = 0): weight MAE, r(jawOpen), r(eyeBlink L/R),
r(mouthSmile L/R), r of the brows, funnel and pucker, the head's position error
(mm), gaze error median (degrees) and the fit's time a frame (one core: OpenBLAS on one thread, as in the app);
then the means over the eight beside the issue's targets for colour only.

With `--landmarks dlib mediapipe` each way is tracked with each landmark source in the same run (default dlib,
the library's; the CLI's verbs use MediaPipe), the brows (browInnerUp_L, browOuterUp_L), mouthFunnel and
mouthPucker scored too; `--ways webcam` keeps to the webcam's frames. `truth` is the ceiling of what the 51
points can tell: the fit given the true landmarks with `TRUTH_PX` of noise, nothing else heard (no pupils, no
scores, no detector): where it falls short of a target, no landmark source reaches it.

    python benchmarks/bench_webcam.py [--landmarks dlib [mediapipe] [truth]] [--ways RGB-D "no depth" webcam]
"""

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from common import machine, private_cache  # noqa: E402

private_cache()
machine()
from rgbd_retarget.app.data import face_landmarker_model, ict_dir  # noqa: E402
from rgbd_retarget.keyshapes.source.ict import load_ict, with_identity  # noqa: E402
from rgbd_retarget.tracking.calibration import CalibrationOptions  # noqa: E402
from rgbd_retarget.tracking.capture.frames import RGBDFrame  # noqa: E402
from rgbd_retarget.tracking.capture.synthetic import Synthetic, WebcamLook  # noqa: E402
from rgbd_retarget.tracking.evaluation import evaluate  # noqa: E402
from rgbd_retarget.tracking.tracker import Tracker  # noqa: E402

FACE = np.arange(0, 9409)
FRAMES, SKIP = 240, 31
PERFORMANCES = (5, 9, 13, 17)
SCORED = ["eyeBlink_L", "eyeBlink_R", "jawOpen", "mouthSmile_L", "mouthSmile_R", "browInnerUp_L", "browOuterUp_L",
          "mouthFunnel", "mouthPucker"]
# well under MediaPipe's own: its mapped points stand 0.9-3.3 px RMS (median 1.3) off the truth on the performances
# they were mapped from (`tracking/face_mesh_51.json`'s rms_px)
TRUTH_PX = 0.5
TARGETS = ("colour only targets: issue 31, MAE <= 0.028, r(jaw) >= 0.93, r(blink) >= 0.90 both, r(smile) >= 0.85 both, "
           "gaze <= 5°; issue 46, MAE <= 0.02, r(blink) >= 0.95, brows >= 0.8, funnel and pucker >= 0.8")
model = load_ict(ict_dir())


def score(performer, frames, landmarks: str) -> dict:
    tracker = Tracker(model, face_region=FACE, calibration=CalibrationOptions(), pupils="disc",
                      detector=face_landmarker_model() if landmarks == "mediapipe" else "dlib")
    with np.errstate(invalid="ignore", divide="ignore"):
        r = evaluate(tracker, performer, frames, FACE, skip=SKIP, correlate=SCORED,
                     landmark_noise=TRUTH_PX if landmarks == "truth" else None)
    c = {n: 0.0 if np.isnan(v) else v for n, v in r["corr"].items()}  # a weight that never moves follows nothing
    return {"MAE": r["mae"], "jaw": c["jawOpen"], "blink L": c["eyeBlink_L"], "blink R": c["eyeBlink_R"],
            "smile L": c["mouthSmile_L"], "smile R": c["mouthSmile_R"], "brow in": c["browInnerUp_L"],
            "brow out": c["browOuterUp_L"], "funnel": c["mouthFunnel"], "pucker": c["mouthPucker"],
            "head mm": 1000 * r["trans"],
            "gaze °": float(np.median(r["gaze_deg"])) if len(r["gaze_deg"]) else float("nan"),
            "fit ms": float(np.median([t.get("fit", 0.0) for t in r["timings"][SKIP:]]))}


DIGITS = {"MAE": 3, "head mm": 1, "gaze °": 1, "fit ms": 1}  # the correlations: 2


def row(label, s) -> str:
    return f"{label:44s} " + "  ".join(f"{k} {v:.{DIGITS.get(k, 2)}f}" for k, v in s.items())


parser = argparse.ArgumentParser()
parser.add_argument("--landmarks", nargs="+", default=["dlib"], choices=["dlib", "mediapipe", "truth"])
WAYS = ["RGB-D", "no depth", "webcam"]
parser.add_argument("--ways", nargs="+", default=WAYS, choices=WAYS)
args = parser.parse_args()
results = {(way, landmarks): [] for way in args.ways for landmarks in args.landmarks}
for identity in (None, 0):
    performer = model if identity is None else with_identity(model, ict_dir(), identity)
    who = "template" if identity is None else f"identity {identity}"
    for seed in PERFORMANCES:
        ways = {}
        if {"RGB-D", "no depth"} & set(args.ways):
            rgbd = list(Synthetic(performer, frames=FRAMES, seed=seed))
            ways = {"RGB-D": rgbd,
                    "no depth": [(RGBDFrame(f.color, np.zeros_like(f.depth), f.intrinsics, f.timestamp_ns, f.index), t)
                                 for f, t in rgbd]}
        if "webcam" in args.ways:
            ways["webcam"] = list(Synthetic(performer, frames=FRAMES, seed=seed, webcam=WebcamLook()))
        for way in args.ways:
            for landmarks in args.landmarks:
                s = score(performer, ways[way], landmarks)
                results[way, landmarks].append(s)
                print(row(f"{who}, performance {seed}, {way}, {landmarks}", s), flush=True)

print(f"\nmeans over the eight ({TARGETS})")
for (way, landmarks), runs in results.items():
    mean = {k: float(np.nanmean([r[k] for r in runs])) for k in runs[0]}
    print(row(f"{way}, {landmarks}", mean))
    print(f"{'':44s} lowest r(blink) {min(min(r['blink L'], r['blink R']) for r in runs):.2f}")
