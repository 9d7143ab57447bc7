"""`retarget <verb>`: the command line. Bad input prints one line and exits with status 2."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rgbd_retarget.keyshapes.errors import InputError

from .avatars import verbs as avatars
from .capture import verbs as capture
from .sessions import verbs as sessions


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
    p.add_argument("--mirror", help="base URL to fetch from instead of each file's origin, a copy of the data folder "
                                    "served over HTTP (default: RETARGET_DATA_MIRROR)")
    p.add_argument("--verify", action="store_true", help="check SHA-256 of every file (slower)")
    p.set_defaults(run=avatars.cmd_data)

    p = verbs.add_parser("info", help="summarise a mesh, a model/rig or a landmark file")
    p.add_argument("path", type=Path)
    p.add_argument("--mesh", type=Path, help="with a landmark file: the mesh it belongs to")
    p.set_defaults(run=avatars.cmd_info)

    p = verbs.add_parser("keyshapes", help="generate an avatar's key shapes (landmark-guided deformation transfer)")
    p.add_argument("avatar", type=Path, help="the avatar's neutral mesh (OBJ, PLY, OFF, STL, glTF/GLB, VRM)")
    p.add_argument("--landmarks", type=Path, required=True, help="its 51 landmarks (JSON or plain text)")
    p.add_argument("--source", type=Path, help="source model: ICT-FaceKit folder or a rig (default: sample ICT)")
    p.add_argument("--method", choices=["paper", "sumner"], default="paper",
                   help="paper: landmark-guided (default); sumner: Sumner & Popovic 2004, the baseline")
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="the rig to write (.glb, .vrm or .npz); a glTF or VRM avatar written as .glb/.vrm comes back "
                        "whole (skeleton, materials, animations kept) with the key shapes as morph targets")
    p.add_argument("--report", type=Path, help="write per-stage timings and per-shape quality as JSON")
    p.add_argument("--names", choices=["ict", "arkit"], default="ict",
                   help="ict: ICT-FaceKit's 57 names (default); arkit: ARKit's 52 (VTuber 'perfect sync')")
    p.add_argument("--part", action="append", default=[], metavar="NAME=KIND",
                   help="say what a part is, where the guess is wrong: eye, teeth, follow (moves with the skin it "
                        "touches) or still (not part of the head); NAME as `retarget info` lists the parts")
    p.set_defaults(run=avatars.cmd_keyshapes)

    p = verbs.add_parser("view", help="look at an avatar in the browser: a slider per key shape, a track to play")
    p.add_argument("avatar", type=Path, help="a rig (.glb, .npz), or an avatar file (.glb, .gltf, .vrm)")
    p.add_argument("--track", type=Path, help="a tracking file to play on it (retarget track's JSON lines)")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    p.add_argument("--open", action="store_true", help="open the page in a browser")
    p.set_defaults(run=avatars.cmd_view)

    p = verbs.add_parser("bake", help="a tracked performance into the avatar's file as a glTF animation")
    p.add_argument("track", type=Path, help="retarget track's JSON lines (or a recording's truth.jsonl)")
    p.add_argument("avatar", type=Path, help="the avatar with key shapes (.glb, .vrm from retarget keyshapes, or .npz)")
    p.add_argument("-o", "--output", type=Path, required=True, help="performance.glb (or .vrm)")
    p.add_argument("--name", default="performance", help="the animation's name (default: performance)")
    p.set_defaults(run=avatars.cmd_bake)

    p = verbs.add_parser("batch", help="key shapes for a catalogue of avatars, here or on a Ray cluster")
    p.add_argument("catalogue", type=Path, help="a folder of meshes with landmark files of the same stem, or a "
                                                "CSV avatar,landmarks[,output]")
    p.add_argument("-o", "--output", type=Path, required=True, help="folder for the rigs and report.csv")
    p.add_argument("--address", help="join a Ray cluster (auto, or ray://host:10001); default: a local Ray")
    p.add_argument("--workers", type=int, default=os.cpu_count(), help="local workers (default: the cores)")
    p.add_argument("--method", choices=["paper", "sumner"], default="paper")
    p.add_argument("--names", choices=["ict", "arkit"], default="ict")
    p.add_argument("--source", type=Path, help="source model: ICT-FaceKit folder or a rig (default: sample ICT)")
    p.add_argument("--report", type=Path, help="also write the report as JSON")
    p.set_defaults(run=avatars.cmd_batch)

    p = verbs.add_parser("sheet", help="a labelled grid of a rig's neutral and key shapes (PNG)")
    p.add_argument("rig", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True)
    p.add_argument("--compare", type=Path, nargs="+", metavar="OTHER_RIG",
                   help="show other rigs of the same avatar beside it, shape by shape")
    p.add_argument("--titles", nargs="+", default=None, metavar="TITLE", help="captions of the rigs, in order")
    p.add_argument("--shapes", nargs="+", help="only these key shapes")
    p.add_argument("--tile", type=int, default=256, help="tile size in pixels")
    p.add_argument("--view", default="front", help="front, three-quarter, left, right, or a yaw in degrees")
    p.set_defaults(run=avatars.cmd_sheet)

    p = verbs.add_parser("render", help="render one frame of a rig (PNG)")
    p.add_argument("rig", type=Path)
    what = p.add_mutually_exclusive_group()
    what.add_argument("--weights", type=Path, help='JSON {"shape": weight, ...} (or a tracker output line)')
    what.add_argument("--shape", help="one key shape at full weight")
    p.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    p.add_argument("-o", "--output", type=Path, required=True)
    p.set_defaults(run=avatars.cmd_render)

    p = verbs.add_parser("devices", help="list connected OAK cameras")
    p.set_defaults(run=capture.cmd_devices)

    p = verbs.add_parser("record", help="record an RGB-D sequence from a camera")
    p.add_argument("--camera", default="oak", help="oak, oak:ID, webcam or webcam:N (default: oak)")
    p.add_argument("-o", "--output", type=Path, required=True, help="a new recording folder")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--calibration", type=Path, help="webcam intrinsics (JSON fx, fy, cx, cy, width, height)")
    p.set_defaults(run=capture.cmd_record)

    p = verbs.add_parser("synth", help="synthesise an RGB-D (--webcam: colour-only) performance of the source model with ground truth")
    p.add_argument("-o", "--output", type=Path, required=True, help="a new recording folder")
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--source", type=Path, help="source model (default: the sample ICT-FaceKit)")
    p.add_argument("--identity", type=int, help="use ICT identity N (0-9) as the performer's face")
    p.add_argument("--webcam", action="store_true",
                   help="film it as a webcam does: colour only, sensor noise, MJPG, blur, exposure drift, jitter")
    p.set_defaults(run=capture.cmd_synth)

    p = verbs.add_parser("track", help="track head pose and blendshape weights through a recording (JSON lines)")
    p.add_argument("recording", type=Path, help="a recording folder, a TUM RGB-D folder or a video file (mp4, mov, "
                                               "webm, avi, mpg: colour only)")
    p.add_argument("--fov", type=float, help=FOV_HELP)
    p.add_argument("-o", "--output", type=Path, required=True, help="track.jsonl")
    p.add_argument("--source", type=Path, help="source model (default: the sample ICT-FaceKit)")
    p.add_argument("--strict", action="store_true", help="refuse a recording with damaged frames (default: skip them)")
    p.add_argument("--processes", choices=("auto", "1", "2"), default="auto",
                   help="2: a frame's landmarks found while the one before is fitted, on two cores; auto (default): "
                        "2 for a recording long enough to win back their slower start, on a machine with two cores")
    _tracker_flags(p)
    p.set_defaults(run=sessions.cmd_track)

    p = verbs.add_parser("demo", help="run the whole product on the sample data (writes demo-output/)")
    p.add_argument("-o", "--output", type=Path, default=Path("demo-output"))
    p.add_argument("--frames", type=int, default=90, help="length of the synthetic performance")
    p.set_defaults(run=sessions.cmd_demo)

    p = verbs.add_parser("landmarks", help="place the avatar's 51 landmarks: automatically, from five, or on a page")
    p.add_argument("action", choices=["auto", "fit", "pick"],
                   help="auto: find a human-like face and cast the detected points; fit: place the rest from a few "
                        "given (--given); pick: place them on a local page")
    p.add_argument("avatar", type=Path)
    p.add_argument("-o", "--output", type=Path, help="landmarks.json (default for pick: AVATAR.landmarks.json)")
    p.add_argument("--given", type=Path, help="fit: a landmark file with the points given and null for the rest "
                                              "(at least the outer eye corners, nose tip and mouth corners)")
    p.add_argument("--preview", type=Path, help="auto, fit: also write a view of the avatar with the points (PNG)")
    p.add_argument("--from", dest="start", type=Path, help="pick: start from these landmarks")
    p.add_argument("--open", action="store_true", help="pick: open the page in a browser")
    p.add_argument("--port", type=int, default=0, help="pick: port on 127.0.0.1 (default: a free one)")
    p.set_defaults(run=avatars.cmd_landmarks)

    for name, helptext in (("live", "drive an avatar from a camera"), ("replay", "drive an avatar from a recording")):
        p = verbs.add_parser(name, help=helptext)
        if name == "replay":
            p.add_argument("recording", type=Path, help="a recording folder, a TUM RGB-D folder or a video file")
            p.add_argument("--fov", type=float, help=FOV_HELP)
            p.add_argument("--every-frame", action="store_true",
                           help="track and write every frame, as fast as it goes (offline renders); by default the "
                                "recording plays at its own timestamps like a camera, and frames the tracker cannot "
                                "take are dropped as live")
            p.add_argument("--speed", type=float, default=1.0,
                           help="play the recording this many times as fast (0.5: half speed; default 1)")
            p.add_argument("--strict", action="store_true",
                           help="refuse a recording with damaged frames (default: skip them and say which)")
        else:
            p.add_argument("--camera", default="oak", help="oak, oak:ID, webcam or webcam:N (default: oak)")
            p.add_argument("--record", type=Path, help="also record the camera into this new folder")
        p.add_argument("--rig", type=Path, required=True, help="the avatar rig (.glb or .npz from retarget keyshapes)")
        p.add_argument("--source", type=Path, help="source model (default: the sample ICT-FaceKit)")
        p.add_argument("--video", type=Path, help="write the side-by-side (camera | fit | avatar) as MP4")
        p.add_argument("--avatar-video", type=Path, help="write the avatar alone as MP4")
        p.add_argument("--frames", type=Path, dest="frames_dir", help="write side-by-side PNG frames into DIR")
        p.add_argument("--osc", nargs="?", const="127.0.0.1:39539", metavar="HOST:PORT",
                       help="stream VMC over OSC/UDP (default 127.0.0.1:39539)")
        p.add_argument("--window", action="store_true", help="show the session in a window")
        p.add_argument("--serve", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                       help="drive the rig's own file (a VRM or GLB) live in a browser page at http://HOST:PORT/ "
                            "(default 127.0.0.1:8765; add ?overlay for OBS's browser source)")
        p.add_argument("--lod", choices=["auto", "full", "visible", "reduced"], default="auto",
                       help="meshes drawn: full; visible (what a camera in front can see); reduced (that, decimated "
                            "to ~10k triangles, shaded like the full mesh); auto (default): reduced on a CPU "
                            "rasteriser such as llvmpipe, full on a GPU")
        _tracker_flags(p)
        p.set_defaults(run=sessions.cmd_session)
    return parser


FOV_HELP = ("a video file's camera: its horizontal field of view in degrees (default 60, a webcam's); it sets how "
            "far the head is from the camera, not how it moves")


def _tracker_flags(p) -> None:
    p.add_argument("--no-calibrate", dest="calibrate", action="store_false",
                   help="track with the source model as it is, not fitted to the user's face")
    p.add_argument("--calibrate-seconds", type=float, default=1.0, metavar="S",
                   help="seconds of neutral face at the start that calibration learns from (default 1)")
    p.add_argument("--landmarks", choices=("mediapipe", "dlib"), default="mediapipe",
                   help="the face's points: MediaPipe's Face Landmarker from the data folder, its blendshape "
                        "scores too (default), or dlib's 68")
    p.add_argument("--pupils", choices=("disc", "net", "off"), default="disc",
                   help="how the gaze's pupils are found: the darkest iris-sized disc in each eye (default), "
                        "OpenSeeFace's pupil network from the data folder, or not at all (no gaze)")
    p.add_argument("--ipd", type=float, metavar="MM",
                   help="your interpupillary distance in mm (an optician's PD): sets the head's distance from a "
                        "webcam's colour alone (default: the adult mean, 63 mm)")

if __name__ == "__main__":
    sys.exit(main())
