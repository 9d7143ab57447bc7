"""`retarget view`: the avatar in the browser (three.js, and three-vrm for a VRM), a slider per key shape or
VRM expression, orbit controls, a tracking file to play, and the file's own animations.

The libraries come from `app/web/node_modules` (installed by the Makefile) through this server: the page
fetches nothing from the internet. The server answers only 127.0.0.1/localhost on its own port and serves
only the page, the avatar, the track and the library's JavaScript files.
"""

from __future__ import annotations

import json
import urllib.parse
from http.server import HTTPServer
from pathlib import Path

from keyshapes.avatar_file import document_of
from keyshapes.errors import InputError
from keyshapes.vrm import is_vrm

from .local_server import LocalHandler

WEB = Path(__file__).with_name("web")
PAGE = Path(__file__).with_name("viewer.html")
LIBRARIES = {"three": WEB / "node_modules" / "three", "three-vrm": WEB / "node_modules" / "@pixiv" / "three-vrm" / "lib"}


def avatar_glb(path) -> tuple[bytes, bool]:
    """The avatar as GLB bytes for the page, and whether it is a VRM."""
    doc = document_of(path)
    return doc.to_bytes(), is_vrm(doc.json)


def library_file(path: str) -> Path | None:
    """`/lib/three/...` or `/lib/three-vrm/...` as a file inside that library, or None (anything else, or a
    path that leaves it)."""
    parts = path.split("/", 3)
    if len(parts) < 4 or parts[1] != "lib" or parts[2] not in LIBRARIES:
        return None
    base = LIBRARIES[parts[2]].resolve()
    file = (base / urllib.parse.unquote(parts[3])).resolve()
    if not file.is_relative_to(base) or file.suffix != ".js" or not file.is_file():
        return None
    return file


def check_libraries() -> None:
    if not (LIBRARIES["three"] / "build" / "three.module.js").is_file():
        raise InputError(f"{WEB}: three.js is not installed there; run make setup (or: cd {WEB} && npm ci)")


def serve(avatar, track=None, port: int = 0) -> HTTPServer:
    """The viewer's server on 127.0.0.1 (a free port when `port` is 0); call `serve_forever()` on it."""
    check_libraries()
    glb, is_vrm = avatar_glb(avatar)
    curves = None
    if track is not None:
        from .tracks import load_track

        curves = json.dumps(load_track(track).to_json()).encode()
    config = json.dumps({"vrm": is_vrm, "track": curves is not None, "name": Path(avatar).name}).encode()

    class Handler(LocalHandler):
        server_version = "retarget-viewer"
        page = "the viewer's page"

        def do_GET(self):
            if self._refused(changes=False):
                return
            path = urllib.parse.urlsplit(self.path).path
            if path == "/":
                self._send(200, PAGE.read_bytes(), "text/html; charset=utf-8")
            elif path == "/config.json":
                self._send(200, config, "application/json")
            elif path == "/avatar.glb":
                self._send(200, glb, "model/gltf-binary")
            elif path == "/track.json" and curves is not None:
                self._send(200, curves, "application/json")
            elif (file := library_file(path)) is not None:
                self._send(200, file.read_bytes(), "text/javascript; charset=utf-8")
            else:
                self._json(404, {"ok": False, "reason": "not found"})

    return HTTPServer(("127.0.0.1", port), Handler)
