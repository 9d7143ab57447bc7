import os

# depthai must never broadcast device discovery or phone home from a test.
os.environ["DEPTHAI_TELEMETRY"] = "0"
os.environ["DEPTHAI_PROTOCOL"] = "usb"

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Caches go to a temporary folder: tests never touch the user's cache or the read-only data folder."""
    os.environ["RETARGET_CACHE"] = str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def ict(_private_cache):
    """The ICT-FaceKit source model from the sample data (RETARGET_DATA)."""
    from rgbd_retarget.app.data import ict_dir
    from rgbd_retarget.keyshapes.source.ict import load_ict

    return load_ict(ict_dir())


@pytest.fixture(scope="session")
def source(ict):
    """The ICT model prepared for transfer (skin surface, gradients of all key shapes)."""
    from rgbd_retarget.keyshapes.method.pipeline import Source

    return Source(ict)


@pytest.fixture(scope="session")
def skin(ict):
    """The ICT skin as an avatar, with its own key shapes as the ground truth of self-transfer."""
    from rgbd_retarget.keyshapes.truth.variants import skin_avatar

    return skin_avatar(ict)


@pytest.fixture(scope="session")
def files(ict, tmp_path_factory):
    """Our own avatar files (tests/avatar_files.py): {"glb" | "vrm1" | "vrm0": (avatar, landmark file)}."""
    from avatar_files import build

    folder = tmp_path_factory.mktemp("avatars")
    return {kind: build(ict, folder, kind) for kind in ("glb", "vrm1", "vrm0")}


@pytest.fixture(scope="session")
def augmented(files, tmp_path_factory):
    """Each of `files` through `retarget keyshapes` (the GLB with ICT names, the VRMs with ARKit's):
    {kind: (output, report)}."""
    import json

    from rgbd_retarget.app.cli import main

    out = tmp_path_factory.mktemp("augmented")
    done = {}
    for kind, (avatar, marks) in files.items():
        target, report = out / f"{kind}{avatar.suffix}", out / f"{kind}.json"
        names = ["--names", "arkit"] if kind != "glb" else []
        assert main(["keyshapes", str(avatar), "--landmarks", str(marks), "-o", str(target), "--report",
                     str(report), *names]) == 0
        done[kind] = target, json.loads(report.read_text())
    return done


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium, headless, WebGL on SwiftShader, driven by Playwright (which downloads no browser). One a
    module: a test that starts Playwright of its own (the picker's) cannot while another is running."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=[
            "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--disable-background-networking", "--disable-component-update", "--no-first-run", "--disable-sync"])
        yield chromium
        chromium.close()


@pytest.fixture
def data_server():
    """A local HTTP server on 127.0.0.1 over the sample-data folder (read, never written), the only network a test
    uses: it answers range requests as GitHub's raw files do, logs each request's path and first byte asked for
    (`requests`), and cuts the next answer for a path short after `cut[path]` bytes (a download cut off)."""
    import functools
    import http.server
    import re
    import threading
    from pathlib import Path

    from rgbd_retarget.app.data import data_dir

    class Files(http.server.SimpleHTTPRequestHandler):
        def do_GET(self):
            path = Path(self.translate_path(self.path))
            if not path.is_file():
                return self.send_error(404)
            whole = path.read_bytes()
            asked = re.fullmatch(r"bytes=(\d+)-", self.headers.get("Range", ""))
            start = int(asked[1]) if asked else 0
            self.server.requests.append((self.path.lstrip("/"), start))
            self.send_response(206 if asked else 200)
            if asked:
                self.send_header("Content-Range", f"bytes {start}-{len(whole) - 1}/{len(whole)}")
            self.send_header("Content-Length", str(len(whole) - start))
            self.end_headers()
            cut = self.server.cut.pop(self.path.lstrip("/"), None)
            self.wfile.write(whole[start:] if cut is None else whole[start:start + cut])

        def log_message(self, *args):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Files, directory=str(data_dir())))
    httpd.requests, httpd.cut = [], {}
    httpd.url = f"http://127.0.0.1:{httpd.server_address[1]}"
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield httpd
    httpd.shutdown()
