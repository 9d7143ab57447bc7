"""`retarget demo`: the whole product on the sample data, with no arguments.

Makes (or reuses from the cache) the rig of the demo avatar, synthesises a short performance (or replays a
recording from `recordings/`), tracks it, and writes a side-by-side video and a key-shape sheet.
"""

from __future__ import annotations

import time
from pathlib import Path

from keyshapes.cache import cache_dir, files_key
from keyshapes.model_io import load_model, save_model
from keyshapes.pipeline import generate

from . import data
from .sources import load_source


def demo_avatar(source):
    """The demo's avatar: a cartoon head made from the source's skin (bigger eyes, wider mouth, a muzzle)."""
    from keyshapes.variants import cartoon, skin_avatar

    return cartoon(skin_avatar(source))


def run_demo(output: Path = Path("demo-output"), frames: int = 90, say=print) -> dict:
    from render.context import headless_context
    from render.images import save_png
    from render.sheet import contact_sheet
    from tracking.sources import open_recording
    from tracking.synthetic import Synthetic
    from tracking.tracker import Tracker

    from .outputs import VideoOutput
    from .session import Session, Views

    timings = {}
    t = time.perf_counter()
    source = load_source()
    timings["load source"] = time.perf_counter() - t

    t = time.perf_counter()
    rig_path = cache_dir() / f"demo-rig-{files_key(sorted(data.ict_dir().glob('*.obj')))}.glb"
    if rig_path.is_file():
        rig = load_model(rig_path)
        say(f"rig: {rig_path} (cached)")
    else:
        rig, report = generate(demo_avatar(source), source)
        save_model(rig_path, rig)
        say(f"rig: {rig.n_shapes} key shapes generated in {sum(report['timings_s'].values()):.1f} s -> {rig_path}")
    timings["rig"] = time.perf_counter() - t

    output.mkdir(parents=True, exist_ok=True)
    ctx = headless_context()
    t = time.perf_counter()
    sheet = output / "sheet.png"
    save_png(sheet, contact_sheet(ctx, rig, tile=192))
    timings["sheet"] = time.perf_counter() - t

    shipped = Path(__file__).resolve().parents[1] / "recordings"
    recordings = sorted(p.parent for p in shipped.glob("*/meta.json"))
    t = time.perf_counter()
    if recordings:
        frames_source = open_recording(recordings[0])
        say(f"performance: {recordings[0]} ({len(frames_source)} frames)")
    else:
        frames_source = Synthetic(source, frames=frames, seed=7).frames()  # renders on the capture thread
        say(f"performance: synthetic, {frames} frames")
    video = output / "demo.mp4"
    views = Views(ctx, source, rig, frames_source.intrinsics)
    session = Session(frames_source, Tracker(source), [VideoOutput(video)], views, every_frame=True, report=None)
    stats = session.run()
    timings["track and render"] = time.perf_counter() - t
    summary = stats.summary()
    say(f"video: {video} ({summary['out']} frames, camera | source fit | avatar)")
    say(f"sheet: {sheet}")
    say("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    say("per frame: " + ", ".join(f"{k} {v['median_ms']:.1f} ms" for k, v in summary["stages"].items()))
    return {"video": video, "sheet": sheet, "stats": summary, "timings": timings}
