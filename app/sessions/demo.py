"""`retarget demo`: the whole product on the sample data, with no arguments.

Makes (or reuses from the cache) the rig of the demo avatar, synthesises a short performance into a recording
(or takes one from `recordings/`), plays it at its own timestamps through the tracker and renderer as
`retarget replay` does, and writes a side-by-side video as long as the performance and a key-shape sheet.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from rgbd_retarget.app import data
from rgbd_retarget.app.sources import load_source
from rgbd_retarget.keyshapes.files.cache import cache_dir, files_key
from rgbd_retarget.keyshapes.files.model_io import load_model, save_model
from rgbd_retarget.keyshapes.method.pipeline import generate

# the demo avatar's colours (RGBA) by ICT part; the skin keeps the renderer's clay
COLOURS = {"eyeball": (245, 245, 240, 255), "teeth": (236, 230, 210, 255), "gums_and_tongue": (170, 70, 80, 255),
           "mouth_socket": (60, 20, 25, 255), "eyelashes": (70, 45, 40, 255)}
IRIS = (60, 110, 150, 255)


def demo_avatar(source):
    """The demo's avatar: not a human face but a cartoon made from the source's whole head (eyes 1.6x larger,
    mouth wider, a short muzzle), with its eyeballs (white, a blue iris where they look), teeth, tongue and
    lashes, so the eyes turn and the jaw opens as the performer's do."""
    from rgbd_retarget.keyshapes.landmarks import Landmarks
    from rgbd_retarget.keyshapes.source.ict import opaque_mask
    from rgbd_retarget.keyshapes.truth.variants import cartoon

    head, used = source.restricted(np.flatnonzero(opaque_mask(source)))
    remap = np.full(source.n_vertices, -1)
    remap[used] = np.arange(len(used))
    head.landmarks = Landmarks.from_vertices(remap[source.landmarks.vertex], head.faces)
    toon = cartoon(head)
    toon.part_names = list(source.part_names)
    toon.vertex_part = source.vertex_part[used]
    toon.colors = _colours(toon)
    return toon


def _colours(model) -> np.ndarray:
    from rgbd_retarget.render.renderer import CLAY

    colours = np.tile(np.array([*np.multiply(CLAY, 255), 255], np.uint8), (model.n_vertices, 1))
    for k, name in enumerate(model.part_names):
        hit = next((c for prefix, c in COLOURS.items() if name.startswith(prefix)), None)
        if hit is not None:
            colours[model.vertex_part == k] = hit
    for side in ("left", "right"):  # the iris: the front of the eyeball (ICT looks along +z), about half its width
        ball = np.flatnonzero(model.vertex_part == model.part_names.index(f"eyeball_{side}"))
        z = model.neutral[ball, 2]
        colours[ball[z > z.max() - 0.08 * np.ptp(z)]] = IRIS
    return colours


def _ict_key() -> str:
    """The cache key of the sample ICT model's files: the demo's rig and performance are made again when they change."""
    return files_key(sorted(data.ict_dir().glob("*.obj")))


def demo_rig(source, say=print):
    """The demo avatar's rig, made once and then taken from the cache."""
    # "cartoon2": the cartoon with eyeballs, teeth and lashes (a new name, so an older cached rig is not reused)
    rig_path = cache_dir() / f"demo-rig-cartoon2-{_ict_key()}.glb"
    if rig_path.is_file():
        say(f"rig: {rig_path} (cached)")
        return load_model(rig_path)
    rig, report = generate(demo_avatar(source), source)
    save_model(rig_path, rig)
    say(f"rig: {rig.n_shapes} key shapes generated in {sum(report['timings_s'].values()):.1f} s -> {rig_path}")
    return rig


def run_demo(output: Path = Path("demo-output"), frames: int = 90, say=print) -> dict:
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png
    from rgbd_retarget.render.sheet import contact_sheet
    from rgbd_retarget.tracking.capture.sources import open_replay
    from rgbd_retarget.tracking.capture.synthetic import PERFORMER, Synthetic, write_synthetic
    from rgbd_retarget.tracking.process import TrackerProcess

    from .outputs import VideoOutput
    from .session import Session, Views

    timings = {}
    t = time.perf_counter()
    source = load_source()
    timings["load source"] = time.perf_counter() - t

    t = time.perf_counter()
    ict_key = _ict_key()
    rig = demo_rig(source, say)
    timings["rig"] = time.perf_counter() - t

    output.mkdir(parents=True, exist_ok=True)
    ctx = headless_context()
    t = time.perf_counter()
    sheet = output / "sheet.png"
    save_png(sheet, contact_sheet(ctx, rig, tile=192))
    timings["sheet"] = time.perf_counter() - t

    shipped = Path(__file__).resolve().parents[2] / "recordings"
    recordings = sorted(p.parent for p in shipped.glob("*/meta.json"))
    t = time.perf_counter()
    if recordings:
        performance = recordings[0]
    else:  # rendered to a recording first (once; cached), so the session gets frames as a camera gives them
        made = cache_dir() / f"demo-performance-{ict_key}-{frames}-{PERFORMER}"
        if not (made / "meta.json").is_file():
            shutil.rmtree(made, ignore_errors=True)
            partial = made.with_name(made.name + ".partial")
            shutil.rmtree(partial, ignore_errors=True)
            write_synthetic(partial, Synthetic(source, frames=frames, seed=7))
            partial.rename(made)
        performance = output / "performance"  # the user's copy, to replay on other rigs
        shutil.rmtree(performance, ignore_errors=True)
        shutil.copytree(made, performance)
    timings["performance"] = time.perf_counter() - t
    # played as `retarget replay` plays it, like a camera: the figures below mean what they mean there and in
    # benchmarks/bench_session.py
    frames_source = open_replay(performance)
    say(f"performance: {performance} ({len(frames_source)} frames at {frames_source.fps:g} fps, played at their "
        "own times like a camera)")
    t = time.perf_counter()
    video = output / "demo.mp4"
    views = Views(ctx, source, rig, frames_source.intrinsics)
    tracker = TrackerProcess(source)  # as `retarget replay` and `live` run it: on the other core
    try:
        stats = Session(frames_source, tracker, [VideoOutput(video)], views, report=None).run()
    finally:
        tracker.close()
    timings["track and render"] = time.perf_counter() - t
    summary = stats.summary()
    say(f"video: {video} (camera | source fit | avatar, {views.detail} meshes; {summary['source_s']:.2f} s of "
        f"performance, {summary['out']} of its {summary['frames_in']} frames shown, {summary['shown_per_s']:.1f} "
        f"a second, {summary['repeated']} repeated for those dropped; latency median "
        f"{summary['latency']['median_ms']:.0f} ms)")
    say(f"sheet: {sheet}")
    say("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    say("per frame: " + ", ".join(f"{k} {v['median_ms']:.1f} ms" for k, v in summary["stages"].items()))
    return {"video": video, "sheet": sheet, "stats": summary, "timings": timings}
