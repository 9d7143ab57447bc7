"""`retarget <verb>`: the command line. Bad input prints one line and exits with status 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from keyshapes.errors import InputError

from . import data


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return args.run(args) or 0
    except InputError as exc:
        print(f"retarget: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("retarget: interrupted", file=sys.stderr)
        return 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="retarget", description="Make any 3D avatar emotive.")
    verbs = parser.add_subparsers(title="verbs", metavar="VERB")

    p = verbs.add_parser("data", help="show where the sample data is and what is there; 'fetch' downloads it")
    p.add_argument("action", nargs="?", choices=["fetch"], help="download missing files from their origins")
    p.add_argument("--dest", type=Path, help="folder to fetch into (default: the data folder in use)")
    p.add_argument("--mirror", help="base URL to fetch from instead of each file's origin")
    p.add_argument("--verify", action="store_true", help="check SHA-256 of every file (slower)")
    p.set_defaults(run=cmd_data)

    p = verbs.add_parser("info", help="summarise a mesh, a model/rig or a landmark file")
    p.add_argument("path", type=Path)
    p.add_argument("--mesh", type=Path, help="with a landmark file: the mesh it belongs to")
    p.set_defaults(run=cmd_info)

    p = verbs.add_parser("keyshapes", help="generate an avatar's key shapes (landmark-guided deformation transfer)")
    p.add_argument("avatar", type=Path, help="the avatar's neutral mesh (OBJ, PLY, OFF, GLB)")
    p.add_argument("--landmarks", type=Path, required=True, help="its 51 landmarks (JSON or plain text)")
    p.add_argument("--source", type=Path, help="source model: ICT-FaceKit folder or a rig (default: sample ICT)")
    p.add_argument("--method", choices=["paper", "sumner"], default="paper",
                   help="paper: landmark-guided (default); sumner: Sumner & Popovic 2004, the baseline")
    p.add_argument("-o", "--output", type=Path, required=True, help="the rig to write (.glb or .npz)")
    p.add_argument("--report", type=Path, help="write per-stage timings and per-shape quality as JSON")
    p.set_defaults(run=cmd_keyshapes)
    return parser


def cmd_data(args) -> int:
    if args.action == "fetch":
        n = data.fetch(args.dest, args.mirror)
        print(f"fetched {n} file(s) into {args.dest or data.data_dir()}")
        return 0
    root = data.data_dir()
    print(f"data folder: {root}  ({'from RETARGET_DATA' if 'RETARGET_DATA' in os.environ else 'default; set RETARGET_DATA to change'})")
    states = data.status(root, verify=args.verify)
    ok = sum(s == "ok" for _, s in states)
    for entry, state in states:
        if state != "ok":
            print(f"  {state:16s} {entry['path']}")
    groups = sorted({str(Path(e['path']).parent) for e, s in states if s == "ok" and "identities" not in e["path"]})
    for g in groups:
        print(f"  found            {g}/")
    print(f"{ok} of {len(states)} files present" + ("" if ok == len(states) else "; run 'retarget data fetch'"))
    return 0


def cmd_info(args) -> int:
    from keyshapes.landmarks import PARTS, load_landmarks
    from keyshapes.mesh_io import cleanup_report
    from keyshapes.model_io import load_model

    path = args.path
    if path.suffix.lower() in (".json", ".txt"):
        if args.mesh is None:
            raise InputError(f"{path}: a landmark file needs its mesh to be checked; add --mesh MESH")
        mesh = load_model(args.mesh)
        marks = load_landmarks(path, mesh.faces, mesh.n_vertices)
        print(f"{path}: 51 landmarks on {args.mesh.name} "
              f"({int((marks.vertex >= 0).sum())} vertices, {int((marks.vertex < 0).sum())} surface points)")
        pts = marks.positions(mesh.neutral, mesh.faces)
        for part, idx in PARTS.items():
            print(f"  {part:11s} {len(idx):2d} points, extent {np.ptp(pts[idx], axis=0).round(4).tolist()}")
        return 0
    model = load_model(path)
    lo, hi = model.neutral.min(axis=0), model.neutral.max(axis=0)
    print(f"{path}: {model.n_vertices} vertices, {len(model.faces)} triangles, {model.n_shapes} key shapes")
    print(f"  bounds {lo.round(4).tolist()} .. {hi.round(4).tolist()}  (size {(hi - lo).round(4).tolist()})")
    if len(model.part_names) > 1:
        counts = np.bincount(model.vertex_part, minlength=len(model.part_names))
        print("  parts: " + ", ".join(f"{n} ({c})" for n, c in zip(model.part_names, counts)))
    extras = [name for name, have in [("uv", model.uv is not None), ("vertex colours", model.colors is not None),
                                      ("texture", model.texture is not None),
                                      ("landmarks", model.landmarks is not None)] if have]
    if extras:
        print("  has " + ", ".join(extras))
    if model.n_shapes:
        mags = np.linalg.norm(model.deltas, axis=2).max(axis=1)
        print("  shapes: " + ", ".join(f"{n} ({m:.3g})" for n, m in zip(model.names, mags)))
    print("  clean-up: " + json.dumps(cleanup_report(model.neutral, model.faces)))
    return 0


def cmd_keyshapes(args) -> int:
    from keyshapes.atomic import atomic_path
    from keyshapes.landmarks import load_landmarks
    from keyshapes.model_io import load_model, save_model
    from keyshapes.pipeline import Options, generate

    from .progress import Progress
    from .sources import load_source

    if args.output.suffix.lower() not in (".glb", ".npz"):
        raise InputError(f"{args.output}: name the rig .glb or .npz")
    avatar = load_model(args.avatar)
    avatar.landmarks = load_landmarks(args.landmarks, avatar.faces, avatar.n_vertices)
    source = load_source(args.source)
    bar = Progress()
    rig, report = generate(avatar, source, Options(method=args.method), progress=bar)
    bar.done()
    save_model(args.output, rig)
    if args.report:
        with atomic_path(args.report) as tmp:
            tmp.write_text(json.dumps(report, indent=1) + "\n")
    t = report["timings_s"]
    print(f"{args.output}: {rig.n_shapes} key shapes on {rig.n_vertices} vertices ({args.method}) in "
          f"{sum(t.values()):.1f} s; " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    for name in ("eyeBlink_L", "eyeBlink_R"):
        if name in report["shapes"]:
            print(f"  {name}: eyelid gap {report['shapes'][name]['eyelid_gap_ratio']:.2f} of neutral")
    if "jawOpen" in report["shapes"]:
        s = report["shapes"]["jawOpen"]
        print(f"  jawOpen: opens {s['jaw_open_ratio']:.2f} mouth sizes (source {s['source_jaw_open_ratio']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
