"""The handlers of the verbs on avatars: data, info, landmarks, keyshapes, batch, sheet, render, bake, view."""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rgbd_retarget.app import data
from rgbd_retarget.keyshapes.errors import InputError


def cmd_data(args) -> int:
    if args.action == "fetch":
        n = data.fetch(args.dest, args.mirror)
        print(f"{args.dest or data.data_dir()}: the sample data is complete ({n} file(s) fetched)")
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
    from rgbd_retarget.keyshapes.files.mesh_io import GLTF_SUFFIXES, MESH_SUFFIXES, cleanup_report, read_mesh
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.landmarks import PARTS, load_landmarks

    path = args.path
    if path.suffix.lower() in (".json", ".txt"):
        if args.mesh is None:
            raise InputError(f"{path}: a landmark file needs its mesh to be checked; add --mesh MESH")
        mesh = load_model(args.mesh)
        marks = load_landmarks(path, mesh.faces, mesh.n_vertices, mesh.file_vertices)
        print(f"{path}: 51 landmarks on {args.mesh.name} "
              f"({int((marks.vertex >= 0).sum())} vertices, {int((marks.vertex < 0).sum())} surface points)")
        pts = marks.positions(mesh.neutral, mesh.faces)
        for part, idx in PARTS.items():
            print(f"  {part:11s} {len(idx):2d} points, extent {np.ptp(pts[idx], axis=0).round(4).tolist()}")
        return 0
    plain = path.suffix.lower() in MESH_SUFFIXES and path.suffix.lower() not in GLTF_SUFFIXES
    model, report = read_mesh(path) if plain and path.is_file() else (load_model(path), None)
    lo, hi = model.neutral.min(axis=0), model.neutral.max(axis=0)
    n_file = model.n_file_vertices
    print(f"{path}: {n_file} vertices, {len(model.faces)} triangles, {model.n_shapes} key shapes")
    if n_file != model.n_vertices:  # a landmark file counts the file's vertices; the method works on the loaded
        how = "split where a vertex has two texture coordinates" if model.n_vertices > n_file else \
            "welded where its triangles' corners meet"
        print(f"  loaded as {model.n_vertices} vertices, {how}; landmark files count the file's {n_file}")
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
    fv = model.file_vertices  # a split's seams are the loader's, not the mesh's: counted on the file's vertices
    if fv is not None and model.n_vertices > fv.n_file:
        report = cleanup_report(model.neutral[fv.loaded], fv.faces)
    elif report is None:
        report = cleanup_report(model.neutral, model.faces)
    print("  clean-up: " + json.dumps(report))
    return 0


def cmd_keyshapes(args) -> int:
    from rgbd_retarget.app.progress import Progress
    from rgbd_retarget.app.sources import load_source
    from rgbd_retarget.keyshapes.atomic import atomic_path
    from rgbd_retarget.keyshapes.files.avatar_file import check_output, save_rig
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.landmarks import load_landmarks
    from rgbd_retarget.keyshapes.method.cores import Beside
    from rgbd_retarget.keyshapes.method.pipeline import Options, Source, generate

    check_output(args.output, args.avatar)
    parts = dict(_part_kind(text) for text in args.part)
    start = time.perf_counter()
    # The avatar's file is parsed in a forked child while this process makes the source ready (open3d's import,
    # its surface, its shapes' gradients): the two take about as long (0.8 s at 178.7k vertices), and neither
    # needs the other until the pipeline starts.
    with Beside(lambda: load_model(args.avatar)) as loading:
        source = Source(load_source(args.source))
        source.gradients  # noqa: B018 (a cached property: what every run needs of the source, made now)
        avatar = loading.result()
    avatar.landmarks = load_landmarks(args.landmarks, avatar.faces, avatar.n_vertices, avatar.file_vertices)
    read = time.perf_counter() - start
    bar = Progress()
    made: dict = {}  # the rig as written (ARKit's names where asked), and the renaming's notes

    def write(rig):  # the rig's file is written by a forked child while the report on its shapes is made
        if args.names == "arkit":
            from rgbd_retarget.keyshapes.arkit import arkit_rig

            rig, made["notes"] = arkit_rig(rig)
        made["rig"], made["writer"] = rig, Beside(lambda: save_rig(staged, rig, args.avatar))

    with atomic_path(args.output) as staged:  # in place only once the report is made too
        try:
            _, report = generate(avatar, source, Options(method=args.method, parts=parts), progress=bar, made=write)
        finally:
            start = time.perf_counter()
            written = made["writer"].result() if "writer" in made else None  # even on an error: no file left open
    bar.done()
    rig = made["rig"]
    if args.names == "arkit":
        report["names"] = {"arkit": made["notes"]}
    report["output"] = written
    report["files_s"] = {"read": round(read, 4), "write": round(time.perf_counter() - start, 4)}
    if args.report:
        with atomic_path(args.report) as tmp:
            tmp.write_text(json.dumps(report, indent=1) + "\n")
    t = report["timings_s"]
    print(f"{args.output}: {rig.n_shapes} key shapes on {rig.n_file_vertices} vertices ({args.method}) in "
          f"{sum(t.values()):.1f} s; " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items())
          + f"; files read in {read:.2f} s, written in {report['files_s']['write']:.2f} s more")
    written = report["output"]
    if "meshes_with_targets" in written:
        vrm = written["vrm_expressions"]
        print(f"  into {args.avatar.name}'s own document: morph targets on {', '.join(written['meshes_with_targets'])}"
              + (f"; VRM {vrm['version']} expressions: {len(vrm['filled'])} presets filled, {len(vrm['kept'])} the "
                 f"file had kept, {vrm['custom']} ARKit customs" if vrm else ""))
    for name in ("eyeBlink_L", "eyeBlink_R"):
        if name in report["shapes"]:
            print(f"  {name}: eyelid gap {report['shapes'][name]['eyelid_gap_ratio']:.2f} of neutral")
    if "jawOpen" in report["shapes"]:
        s = report["shapes"]["jawOpen"]
        print(f"  jawOpen: opens {s['jaw_open_ratio']:.2f} mouth sizes (source {s['source_jaw_open_ratio']:.2f})")
    return 0


def _part_kind(text: str) -> tuple[str, str]:
    from rgbd_retarget.keyshapes.method.parts import NAMED_KINDS

    name, _, kind = text.rpartition("=")
    if not name or kind not in NAMED_KINDS:
        raise InputError(f"--part {text}: write NAME=KIND with KIND one of {', '.join(NAMED_KINDS)}")
    return name, kind


def cmd_batch(args) -> int:
    """Exit status: the number of avatars that failed or are unfinished (at most 100); 0 when every rig was made or
    up to date."""
    from rgbd_retarget.app.progress import Progress
    from rgbd_retarget.app.sources import load_source

    from .batch import Interrupted, Lost, catalogue, run, summary, write_report

    if args.workers is None or args.workers < 1:
        raise InputError(f"--workers {args.workers}: give at least one worker")
    items = catalogue(args.catalogue, args.output)
    args.output.mkdir(parents=True, exist_ok=True)
    source = load_source(args.source)
    bar = Progress()
    lost = None
    try:
        rows = run(items, source, args.workers, args.address, args.method, args.names,
                   progress=lambda done, failed, total: bar("batch", done, total,
                                                            f"{failed} failed, {bar.rate_note(done, total)}"))
    except Interrupted as stop:  # what finished stays finished, and the report says what did not
        bar.done()
        write_report(stop.rows, args.output / "report.csv", args.report)
        raise
    except Lost as gone:  # the same, when the cluster went away
        rows, lost = gone.rows, gone.reason
    bar.done()
    write_report(rows, args.output / "report.csv", args.report)
    counts = summary(rows)
    for row in rows:
        if row["status"] == "failed":
            print(f"  failed  {row['avatar']}: {row['error']}")
    print(f"{args.output / 'report.csv'}: {len(rows)} avatars, " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    if lost:
        print(f"{counts.get('unfinished', 0)} avatars unfinished: {lost}; the finished rigs are kept, and running the "
              "same command again makes the rest", file=sys.stderr)
    return min(counts.get("failed", 0) + counts.get("unfinished", 0), 100)


def _subset(model, names):
    if not names:
        return model
    return model.with_shapes(model.deltas[[model.index(n) for n in names]], names)


def cmd_sheet(args) -> int:
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png
    from rgbd_retarget.render.sheet import compare_sheet, contact_sheet

    rig = _subset(load_model(args.rig), args.shapes)
    ctx = headless_context()
    if args.compare:
        rigs = [rig] + [_subset(load_model(p), args.shapes) for p in args.compare]
        titles = args.titles or [args.rig.stem] + [p.stem for p in args.compare]
        if len(titles) != len(rigs):
            raise InputError(f"--titles: {len(titles)} captions for {len(rigs)} rigs; give one per rig")
        image = compare_sheet(ctx, rigs, titles, tile=args.tile, view=args.view)
    else:
        image = contact_sheet(ctx, rig, tile=args.tile, view=args.view)
    save_png(args.output, image)
    print(f"{args.output}: {image.shape[1]}x{image.shape[0]}, {rig.n_shapes + 1} tiles")
    return 0


def load_weights(path: Path) -> dict:
    """A weights file: a JSON object of shape weights, or a tracker line with a "weights" object."""
    try:
        doc = json.loads(path.read_text().strip().splitlines()[0])
    except (OSError, IndexError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read weights ({exc.__class__.__name__}); expected JSON {{\"shape\": weight}}") from None
    weights = doc.get("weights", doc) if isinstance(doc, dict) else None
    if not isinstance(weights, dict) or not all(isinstance(v, (int, float)) for v in weights.values()):
        raise InputError(f"{path}: expected a JSON object of shape weights")
    return weights


def cmd_render(args) -> int:
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.render.camera import Intrinsics, front_rotation, look_at_model
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png
    from rgbd_retarget.render.renderer import Renderer

    rig = load_model(args.rig)
    weights = load_weights(args.weights) if args.weights else ({args.shape: 1.0} if args.shape else {})
    rig.weight_vector(weights)  # unknown names fail here, before a context is made
    k = Intrinsics.from_fov(*args.size, 35.0)
    renderer = Renderer(headless_context(), rig, k)
    renderer.draw(weights, *look_at_model(rig.neutral, k, front_rotation(rig)))
    save_png(args.output, renderer.read_color())
    print(f"{args.output}: {args.size[0]}x{args.size[1]}")
    return 0


def cmd_landmarks(args) -> int:
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.files.vrm import head_focus
    from rgbd_retarget.keyshapes.landmarks import save_landmarks
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png

    from .landmarks_auto import contour_warnings

    avatar = load_model(args.avatar)
    if args.action == "pick":
        return _pick(args, avatar)
    if args.output is None:
        raise InputError("name the landmark file to write with -o landmarks.json")
    if args.action == "fit":
        return _fit(args, avatar)
    ctx = headless_context()
    found, fitted = automatic(ctx, avatar, head_focus(args.avatar))
    marks, confidence = fitted.landmarks, fitted.confidence
    save_landmarks(args.output, marks, avatar.file_vertices, confidence)
    if args.preview:  # the 51 as written, as `landmarks fit` shows them: the five the rest are placed from green
        from .landmarks_fit import preview

        save_png(args.preview, preview(ctx, avatar, fitted))
    low = int((confidence < 0.3).sum())
    print(f"{args.output}: 51 landmarks (detector score {found.score:.2f}, mean confidence "
          f"{confidence.mean():.2f}{f', {low} below 0.3: check them' if low else ''})")
    for line in contour_warnings(marks.positions(avatar.neutral, avatar.faces)):
        print(f"  warning: {line}".replace("AVATAR", str(args.avatar)).replace("FILE", str(args.output)))
    return 0


def automatic(ctx, avatar, focus=None):
    """`landmarks auto`'s points: the detector's, cast onto the mesh (`find_landmarks`), then all but its five
    (outer eye corners, nose tip, mouth corners) placed from those as `landmarks fit` places them. Against the
    landmarks the heads were made with (`bench_landmarks.py auto`), the cast points erred a median 0.028-0.043 eye
    spans and the placed 0.006-0.027, the game character's right blink leaving 0.30 of the gap against 0.20; on
    Demosthenes 0.42 against -0.09. Returns (the detection, the `FittedLandmarks`: the five's confidence as
    cast)."""
    from rgbd_retarget.app.sources import load_source

    from .landmarks_auto import find_landmarks
    from .landmarks_fit import FIVE, fit_landmarks

    found = find_landmarks(ctx, avatar, focus=focus)
    fitted = fit_landmarks(avatar, load_source(), found.landmarks.only(list(FIVE)), "the automatic landmarks")
    confidence = fitted.confidence.copy()
    confidence[list(FIVE)] = found.confidence[list(FIVE)]
    return found, replace(fitted, confidence=confidence)


def _fit(args, avatar) -> int:
    from rgbd_retarget.app.sources import load_source
    from rgbd_retarget.keyshapes.landmarks import NAMES, load_landmarks, save_landmarks
    from rgbd_retarget.render.context import headless_context
    from rgbd_retarget.render.images import save_png

    from .landmarks_fit import doubted, fit_landmarks, preview

    if args.given is None:
        raise InputError("name the points you give with --given PARTIAL.json (null for each point not given)")
    given = load_landmarks(args.given, avatar.faces, avatar.n_vertices, avatar.file_vertices, partial=True)
    fitted = fit_landmarks(avatar, load_source(), given, str(args.given))
    save_landmarks(args.output, fitted.landmarks, avatar.file_vertices, fitted.confidence)
    if args.preview:
        save_png(args.preview, preview(headless_context(), avatar, fitted))
    placed = ~fitted.given
    low = [NAMES[i] for i in doubted(fitted)]
    print(f"{args.output}: 51 landmarks ({int(fitted.given.sum())} given, {int(placed.sum())} placed, mean "
          f"confidence {fitted.confidence[placed].mean():.2f}"
          f"{f'; {len(low)} below 0.3, check: ' + ', '.join(low) if low else ''})")
    return 0


def _pick(args, avatar) -> int:
    from rgbd_retarget.app.sources import load_source
    from rgbd_retarget.keyshapes.files.vrm import head_focus
    from rgbd_retarget.keyshapes.landmarks import load_landmarks
    from rgbd_retarget.render.context import headless_context

    from .picker import Picker, serve

    ctx = headless_context()
    output = args.output or Path(f"{args.avatar.stem}.landmarks.json")
    if args.start:  # a partial file (null for points not placed yet) is a start too
        start = load_landmarks(args.start, avatar.faces, avatar.n_vertices, avatar.file_vertices, partial=True)
    else:
        try:
            start = automatic(ctx, avatar, head_focus(args.avatar))[1].landmarks
            print("starting from the automatic landmarks")
        except InputError:
            start = None
    avatar.landmarks = start if start is not None and start.given.all() else None  # the page's first view faces it
    server = serve(Picker(ctx, avatar, load_source(), output, start), args.port)
    return _serve(server, "landmark picker", f"saves to {output}", args.open)


def _serve(server, what: str, note: str, open_page: bool) -> int:
    """Serve a local page until Ctrl-C, printing its address."""
    import webbrowser

    url = f"http://127.0.0.1:{server.server_address[1]}/"
    print(f"{what}: {url}  ({note}; Ctrl-C to stop)", flush=True)
    if open_page:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def cmd_bake(args) -> int:
    from rgbd_retarget.app.tracks import load_track
    from rgbd_retarget.keyshapes.files.avatar_file import document_of
    from rgbd_retarget.keyshapes.files.gltf_animation import add_performance
    from rgbd_retarget.keyshapes.files.vrm import is_vrm

    suffix = args.output.suffix.lower()
    if suffix not in (".glb", ".vrm"):
        raise InputError(f"{args.output}: name the performance .glb (or .vrm for a VRM avatar)")
    curves = load_track(args.track)
    doc = document_of(args.avatar)
    if suffix == ".vrm" and not is_vrm(doc.json):
        raise InputError(f"{args.avatar}: not a VRM, so {args.output.name} would not be one; name it .glb")
    done = add_performance(doc, curves.times, curves.weights, curves.rotations, name=args.name)
    doc.save(args.output)
    print(f"{args.output}: animation {args.name!r}, {len(curves.times)} keyframes over {curves.times[-1]:.1f} s; "
          f"weights of {', '.join(map(str, done['nodes']))} ({done['matched']} key shapes from the track)"
          + (f"; head turns on {done['head']}" if done["head"] is not None else "; no head node found to turn"))
    return 0


def cmd_view(args) -> int:
    from .viewer import serve

    server = serve(args.avatar, args.track, args.port)
    return _serve(server, "viewer", f"{args.avatar.name}" + (f" with {args.track.name}" if args.track else ""),
                  args.open)
