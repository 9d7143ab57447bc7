"""`retarget landmarks pick`: a local page for placing the 51 landmarks by hand.

The server renders the avatar for the page (so the page needs no 3D library) from the orbit the user drags,
and casts each click through the same camera onto the mesh (open3d). Beside it, a picture of the source face
shows which landmark comes next. A face no detector knows starts with the five the fit needs (the outer eye
corners, the nose tip, the mouth corners, in that order); "place the rest" places the others from the points
placed so far (`landmarks_fit`), each then dragged where it belongs. It serves only its own page and API,
validates every request, and listens on 127.0.0.1 only. One thread serves requests, so the GL context stays on
the thread that made it.
"""

from __future__ import annotations

import json
import math
import urllib.parse
from http.server import HTTPServer
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rgbd_retarget.app.local_server import LocalHandler
from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.landmarks import NAMES, N_LANDMARKS, Landmarks, save_landmarks
from rgbd_retarget.keyshapes.method.closest import barycentric
from rgbd_retarget.keyshapes.model import BlendshapeModel
from rgbd_retarget.render.camera import Intrinsics, front_rotation, look_at_model
from rgbd_retarget.render.renderer import Renderer

from .landmarks_fit import FIVE, doubted, fit_landmarks

MAX_SIDE = 2048
PAGE = Path(__file__).with_name("picker.html")


def view_pose(model: BlendshapeModel, k: Intrinsics, base: np.ndarray, yaw: float, pitch: float, zoom: float):
    """The camera pose of an orbit: the model turned by yaw/pitch (degrees) after `base`, framed, then zoomed."""
    turn = Rotation.from_euler("xy", [pitch, yaw], degrees=True).as_matrix() @ base
    r, t = look_at_model(model.neutral, k, turn, margin=1.1)
    centre = r @ model.neutral.mean(axis=0) + t
    return r, t + np.array([0.0, 0.0, (1.0 / zoom - 1.0) * centre[2]])


class Picker:
    """The state behind the page: the avatar, the points placed so far, the undo history, the output file."""

    def __init__(self, ctx, avatar: BlendshapeModel, source: BlendshapeModel, output: Path, start: Landmarks | None):
        import open3d as o3d

        self.ctx, self.avatar, self.source, self.output = ctx, avatar, source, Path(output)
        self.base = front_rotation(avatar) if avatar.landmarks is not None else np.eye(3)
        self.points: list = [None] * N_LANDMARKS
        if start is not None:  # a partial start (null points) leaves those to place
            self.points = [(int(f), [float(x) for x in b]) if f >= 0 else None for f, b in zip(start.face, start.bary)]
        self.by_fit: set = set()  # the points the last "place the rest" placed (not given: a refit moves them)
        self.doubted: set = set()  # of those, the ones it placed with little confidence: red until dragged
        self.history: list = []  # per step: [(index, its point before)], and `by_fit` and `doubted` before
        self.renderers = {}
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(avatar.neutral.astype(np.float32)),
                                 o3d.core.Tensor(avatar.faces.astype(np.uint32)))
        self._reference = self._reference_view()

    def renderer(self, model, w, h):
        key = (id(model), w, h)
        if key not in self.renderers:
            self.renderers[key] = Renderer(self.ctx, model, Intrinsics.from_fov(w, h, 30.0))
        return self.renderers[key]

    def positions(self) -> list:
        out = []
        for p in self.points:
            if p is None:
                out.append(None)
            else:
                corners = self.avatar.neutral[self.avatar.faces[p[0]]]
                out.append(np.asarray(p[1]) @ corners)
        return out

    def screen_points(self, yaw, pitch, zoom, w, h) -> list:
        """Pixels of the placed points in a view (None where unplaced or hidden behind the surface)."""
        r = self.renderer(self.avatar, w, h)
        rot, t = view_pose(self.avatar, r.intrinsics, self.base, yaw, pitch, zoom)
        r.draw(None, rot, t)
        depth = r.read_depth()
        out = []
        for p in self.positions():
            if p is None:
                out.append(None)
                continue
            c = rot @ p + t
            u, v = r.intrinsics.project(c[None])[0]
            ui, vi = int(round(u)), int(round(v))
            seen = 0 <= ui < w and 0 <= vi < h and (depth[vi, ui] == 0 or c[2] <= depth[vi, ui] * 1.002 + 1e-9)
            out.append([float(u), float(v)] if seen else None)
        return out

    def view(self, yaw, pitch, zoom, w, h, current) -> bytes:
        points = self.screen_points(yaw, pitch, zoom, w, h)  # draws the view too
        image = self.renderer(self.avatar, w, h).read_color().copy()
        for i, p in enumerate(points):
            if p is not None:
                colour = ((255, 200, 40) if i == current else (235, 60, 60) if i in self.doubted
                          else (90, 170, 255) if i in self.by_fit else (60, 230, 90))
                cv2.circle(image, (int(round(p[0])), int(round(p[1]))), 5 if i == current else 3, colour, -1,
                           cv2.LINE_AA)
        return _png(image)

    def place(self, i, yaw, pitch, zoom, w, h, u, v) -> dict:
        import open3d as o3d

        k = Intrinsics.from_fov(w, h, 30.0)
        rot, t = view_pose(self.avatar, k, self.base, yaw, pitch, zoom)
        d_cam = k.unproject(u, v, 1.0)
        origin = rot.T @ (-t)  # the camera centre in model space
        direction = rot.T @ d_cam
        ray = np.r_[origin, direction / np.linalg.norm(direction)].astype(np.float32)[None]
        hit = self.scene.cast_rays(o3d.core.Tensor(ray))
        t_hit = float(hit["t_hit"].numpy()[0])
        if not math.isfinite(t_hit):
            return {"ok": False, "reason": "the click missed the avatar"}
        face = int(hit["primitive_ids"].numpy()[0])
        p = origin + t_hit * ray[0, 3:]
        bary = barycentric(p[None], self.avatar.neutral[self.avatar.faces[face]][None])[0]
        self.history.append(([(i, self.points[i])], set(self.by_fit), set(self.doubted)))
        self.points[i] = (face, [float(x) for x in bary])
        self.by_fit.discard(i)  # placed by hand: given from now on
        self.doubted.discard(i)
        return {"ok": True, "face": face, "bary": self.points[i][1], "next": self.next_free(i)}

    def next_free(self, after: int) -> int:
        """The next landmark to place: the fit's five first (in their order), then the others after `after`."""
        for j in FIVE:
            if self.points[j] is None:
                return j
        for j in list(range(after + 1, N_LANDMARKS)) + list(range(0, after + 1)):
            if self.points[j] is None:
                return j
        return after

    def place_rest(self) -> dict:
        """Place every landmark not given (not placed, or placed by the last fit) from those given."""
        given = [i for i, p in enumerate(self.points) if p is not None and i not in self.by_fit]
        rest = [i for i in range(N_LANDMARKS) if i not in given]
        if not rest:
            return {"ok": False, "reason": "every landmark is placed by hand; nothing to place"}
        marks = Landmarks(-np.ones(N_LANDMARKS, dtype=np.int64), np.tile([1.0, 0.0, 0.0], (N_LANDMARKS, 1)),
                          -np.ones(N_LANDMARKS, dtype=np.int64))
        for i in given:
            marks.face[i], marks.bary[i] = self.points[i][0], self.points[i][1]
        try:
            fitted = fit_landmarks(self.avatar, self.source, marks, "the points placed")
        except InputError as exc:
            return {"ok": False, "reason": str(exc).removeprefix("the points placed: ")}
        self.history.append(([(i, self.points[i]) for i in rest], set(self.by_fit), set(self.doubted)))
        for i in rest:
            self.points[i] = (int(fitted.landmarks.face[i]), [float(x) for x in fitted.landmarks.bary[i]])
        self.by_fit, self.doubted = set(rest), set(doubted(fitted).tolist())
        return {"ok": True, "placed": len(rest), "check": [NAMES[i] for i in sorted(self.doubted)]}

    def undo(self) -> dict:
        if not self.history:
            return {"ok": False, "reason": "nothing to undo"}
        changes, self.by_fit, self.doubted = self.history.pop()
        for i, previous in changes:
            self.points[i] = previous
        return {"ok": True, "index": changes[0][0], "count": len(changes)}

    def save(self) -> dict:
        missing = [i for i, p in enumerate(self.points) if p is None]
        if missing:
            return {"ok": False, "reason": f"{len(missing)} landmarks are not placed yet (first: {NAMES[missing[0]]})"}
        marks = Landmarks(np.array([p[0] for p in self.points]), np.array([p[1] for p in self.points]),
                          -np.ones(N_LANDMARKS, dtype=np.int64))
        try:
            marks.validate(self.avatar.n_vertices, len(self.avatar.faces), "picked landmarks")
        except InputError as exc:
            return {"ok": False, "reason": str(exc)}
        save_landmarks(self.output, marks, self.avatar.file_vertices)
        return {"ok": True, "path": str(self.output)}

    def _reference_view(self):
        k = Intrinsics.from_fov(360, 360, 30.0)
        r = Renderer(self.ctx, self.source, k)
        front = self.source.landmark_positions()
        centre = front.mean(axis=0)
        rot, t = look_at_model(centre + 1.8 * (front - centre), k, front_rotation(self.source), margin=1.0)
        r.draw(None, rot, t)
        pixels = k.project(self.source.landmark_positions() @ rot.T + t)
        return r.read_color().copy(), pixels

    def reference(self, current: int) -> bytes:
        image, pixels = self._reference
        image = image.copy()
        for i, (u, v) in enumerate(pixels):
            colour, size = ((255, 200, 40), 6) if i == current else ((60, 230, 90) if self.points[i] else (200, 80, 80), 3)
            cv2.circle(image, (int(round(u)), int(round(v))), size, colour, -1, cv2.LINE_AA)
        return _png(image)

    def state(self) -> dict:
        return {"names": list(NAMES), "placed": [p is not None for p in self.points], "five": list(FIVE),
                "by_fit": sorted(self.by_fit), "doubted": sorted(self.doubted),
                "next": self.next_free(-1) if None in self.points else 0, "output": str(self.output)}


def _png(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return data.tobytes()


def _number(query: dict, name: str, lo: float, hi: float, default=None) -> float:
    raw = query.get(name, [None])[0] if isinstance(query.get(name), list) else query.get(name)
    if raw is None:
        if default is None:
            raise ValueError(f"missing {name}")
        return default
    value = float(raw)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be within {lo}..{hi}")
    return value


def make_handler(picker: Picker):
    class Handler(LocalHandler):
        server_version = "retarget-picker"
        page = "the picker's page"

        def do_GET(self):
            if self._refused(changes=False):
                return
            url = urllib.parse.urlsplit(self.path)
            q = urllib.parse.parse_qs(url.query)
            try:
                if url.path == "/":
                    self._send(200, PAGE.read_bytes(), "text/html; charset=utf-8")
                elif url.path == "/api/state":
                    self._json(200, picker.state())
                elif url.path == "/api/view.png":
                    w, h = int(_number(q, "w", 64, MAX_SIDE)), int(_number(q, "h", 64, MAX_SIDE))
                    self._send(200, picker.view(_number(q, "yaw", -720, 720), _number(q, "pitch", -90, 90),
                                                _number(q, "zoom", 0.2, 8), w, h,
                                                int(_number(q, "current", 0, N_LANDMARKS - 1, 0))), "image/png")
                elif url.path == "/api/points":
                    w, h = int(_number(q, "w", 64, MAX_SIDE)), int(_number(q, "h", 64, MAX_SIDE))
                    self._json(200, {"points": picker.screen_points(_number(q, "yaw", -720, 720),
                                                                    _number(q, "pitch", -90, 90),
                                                                    _number(q, "zoom", 0.2, 8), w, h)})
                elif url.path == "/api/reference.png":
                    self._send(200, picker.reference(int(_number(q, "current", 0, N_LANDMARKS - 1, 0))), "image/png")
                else:
                    self._json(404, {"ok": False, "reason": "not found"})
            except ValueError as exc:
                self._json(400, {"ok": False, "reason": str(exc)})

        def do_POST(self):
            if self._refused(changes=True):
                return
            url = urllib.parse.urlsplit(self.path)
            try:
                length = int(self.headers.get("Content-Length", "0"))
                if length > 4096:
                    raise ValueError("request too large")
                body = json.loads(self.rfile.read(length) or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("expected a JSON object")
                if url.path == "/api/place":
                    w, h = int(_number(body, "w", 64, MAX_SIDE)), int(_number(body, "h", 64, MAX_SIDE))
                    self._json(200, picker.place(int(_number(body, "index", 0, N_LANDMARKS - 1)),
                                                 _number(body, "yaw", -720, 720), _number(body, "pitch", -90, 90),
                                                 _number(body, "zoom", 0.2, 8), w, h,
                                                 _number(body, "u", 0, w), _number(body, "v", 0, h)))
                elif url.path == "/api/undo":
                    self._json(200, picker.undo())
                elif url.path == "/api/rest":
                    self._json(200, picker.place_rest())
                elif url.path == "/api/save":
                    self._json(200, picker.save())
                else:
                    self._json(404, {"ok": False, "reason": "not found"})
            except (ValueError, json.JSONDecodeError) as exc:
                self._json(400, {"ok": False, "reason": str(exc)})

    return Handler


def serve(picker: Picker, port: int = 0) -> HTTPServer:
    """The picker's server on 127.0.0.1 (a free port when `port` is 0); call `serve_forever()` on it."""
    return HTTPServer(("127.0.0.1", port), make_handler(picker))
