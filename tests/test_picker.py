"""The landmark picker page in a real browser (Debian's chromium, headless, driven by Playwright), and its
server's refusals."""

import json
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import trimesh

from rgbd_retarget.keyshapes import load_landmarks, save_landmarks
from rgbd_retarget.keyshapes.landmarks import dlib
from rgbd_retarget.render.camera import Intrinsics
from rgbd_retarget.render.camera import front_rotation

ROOT = Path(__file__).resolve().parents[1]
W = H = 720


@pytest.fixture(scope="module")
def picker(skin, tmp_path_factory):
    folder = tmp_path_factory.mktemp("pick")
    mesh = folder / "head.ply"
    trimesh.Trimesh(skin.neutral, skin.faces, process=False).export(mesh)
    start = folder / "start.json"
    save_landmarks(start, skin.landmarks)
    out = folder / "picked.json"
    proc = subprocess.Popen([sys.executable, "-m", "rgbd_retarget.app", "landmarks", "pick", str(mesh), "--from", str(start),
                             "-o", str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("landmark picker: http://127.0.0.1:"), line
    url = line.split()[2]
    yield url, out, folder
    proc.terminate()
    proc.wait(timeout=10)


def pixel_of(model, point, base=None):
    """Where the page's first view shows a model-space point (the picker's own camera)."""
    from rgbd_retarget.app.avatars.picker import view_pose

    k = Intrinsics.from_fov(W, H, 30.0)
    r, t = view_pose(model, k, front_rotation(model) if base is None else base, 0.0, 0.0, 1.0)
    return k.project((r @ point + t)[None])[0]


@pytest.fixture(scope="module")
def cartoon_picker(ict, tmp_path_factory):
    """The picker on a big-eyed cartoon (eyeballs and teeth pieces of their own) with nothing placed, as a face
    no detector knows starts; the cartoon's own landmarks (by construction)."""
    from avatar_files import BIG_EYED, build, creature_parts

    folder = tmp_path_factory.mktemp("five")
    path, truth = build(ict, folder, "glb", creature_parts(ict, BIG_EYED), "cartoon")
    empty = folder / "empty.json"
    empty.write_text(json.dumps({"scheme": "dlib51", "points": [None] * 51}))
    out = folder / "picked.json"
    proc = subprocess.Popen([sys.executable, "-m", "rgbd_retarget.app", "landmarks", "pick", str(path), "--from",
                             str(empty), "-o", str(out)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.startswith("landmark picker: http://127.0.0.1:"), line
    yield line.split()[2], path, truth, out, folder
    proc.terminate()
    proc.wait(timeout=10)


def test_five_clicks_place_the_rest_in_a_browser(cartoon_picker, browser, ict):
    """Click the five the page asks for, "Place the rest", undo it and place again, drag one, save."""
    from rgbd_retarget.app.avatars.landmarks_fit import FIVE, fit_landmarks
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.landmarks import NAMES

    url, path, truth_file, out, folder = cartoon_picker
    avatar = load_model(path)
    truth = load_landmarks(truth_file, avatar.faces, avatar.n_vertices).positions(avatar.neutral, avatar.faces)
    page = browser.new_page(viewport={"width": 1200, "height": 780})
    page.goto(url)
    page.wait_for_selector("#list div")
    page.wait_for_function("document.getElementById('view').complete")
    box = page.locator("#view").bounding_box()
    status = "document.getElementById('status').textContent"

    def at(p):
        u, v = pixel_of(avatar, p, np.eye(3))
        return box["x"] + u * box["width"] / W, box["y"] + v * box["height"] / H

    assert "Click the five, in order" in page.inner_text("#guide")
    centre = truth.mean(axis=0)
    for i in FIVE:
        # the page asks for the five in order
        page.wait_for_function(f"document.getElementById('current').textContent.endsWith({json.dumps(NAMES[i])})")
        page.mouse.click(*at(truth[i] + 0.03 * (truth[i] - centre)))  # a little outside: on the skin
        page.wait_for_function(f"{status} === 'placed ' + {json.dumps(NAMES[i])}")
    page.click("#rest")
    page.wait_for_function(f"{status} === 'placed the other 46'")
    page.click("#undo")
    page.wait_for_function(f"{status} === 'undone'")
    assert page.evaluate("fetch('/api/state').then(r => r.json()).then(s => s.placed.filter(x => x).length)") == 5
    page.click("#rest")
    page.wait_for_function(f"{status} === 'placed the other 46'")
    page.wait_for_function("document.getElementById('view').complete")
    page.wait_for_timeout(300)
    assert "Click the five" not in page.inner_text("#guide")
    # drag the nose bridge's top (placed by the fit) up by a centimetre, and save
    top = dlib(27)
    state = page.evaluate("fetch('/api/state').then(r => r.json())")
    assert top in state["by_fit"] and not set(FIVE) & set(state["by_fit"])
    shown = page.evaluate(f"fetch('/api/points?yaw=0&pitch=0&zoom=1&w={W}&h={H}').then(r => r.json())")["points"]
    x0, y0 = box["x"] + shown[top][0] * box["width"] / W, box["y"] + shown[top][1] * box["height"] / H
    up = np.subtract(*[pixel_of(avatar, q, np.eye(3)) for q in (truth[top] + [0, 0.01, 0], truth[top])])
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + up[0] / 2, y0 + up[1] / 2)
    page.mouse.move(x0 + up[0], y0 + up[1])
    page.mouse.up()
    page.wait_for_function(f"{status} === 'placed ' + {json.dumps(NAMES[top])}")
    page.click("#save")
    page.wait_for_function(f"{status}.startsWith('saved')")
    page.screenshot(path=str(folder / "five.png"))
    page.close()
    saved = load_landmarks(out, avatar.faces, avatar.n_vertices)
    got = saved.positions(avatar.neutral, avatar.faces)
    span = np.linalg.norm(truth[dlib(36)] - truth[dlib(45)])
    assert np.linalg.norm(got[list(FIVE)] - truth[list(FIVE)], axis=1).max() < 0.08 * span  # clicked near them
    # the others are the fit's from the five clicked, the dragged one a centimetre above its place
    given = load_landmarks(out, avatar.faces, avatar.n_vertices)
    rest = np.setdiff1d(np.arange(51), FIVE)
    given.face[rest] = -1
    expected = fit_landmarks(avatar, ict, given).landmarks.positions(avatar.neutral, avatar.faces)
    others = np.setdiff1d(rest, [top])
    assert np.abs(got[others] - expected[others]).max() < 1e-6
    assert 0.006 < (got[top] - expected[top])[1] < 0.014
    assert np.median(np.linalg.norm(got[others] - truth[others], axis=1)) < 0.1 * span
    assert (folder / "five.png").stat().st_size > 10_000



def test_picking_dragging_undo_and_save_in_a_browser(picker, skin, browser):
    url, out, folder = picker
    points = skin.landmark_positions()
    nose = points[dlib(30)]
    page = browser.new_page(viewport={"width": 1200, "height": 780})
    page.goto(url)
    page.wait_for_selector("#list div")
    image = page.locator("#view")
    page.wait_for_function("document.getElementById('view').complete")
    box = image.bounding_box()

    def at(p):
        u, v = pixel_of(skin, p)
        return box["x"] + u * box["width"] / W, box["y"] + v * box["height"] / H

    # choose the nose tip in the list, click it onto the mouth corner's spot, then undo it
    page.locator("#list div").nth(dlib(30)).click()
    x, y = at(points[dlib(48)])
    page.mouse.click(x, y)
    page.wait_for_function("document.getElementById('status').textContent.startsWith('placed')")
    page.click("#undo")
    page.wait_for_function("document.getElementById('status').textContent === 'undone'")
    # drag the left brow's outer point onto the forehead
    x0, y0 = at(points[dlib(26)])
    x1, y1 = at(points[dlib(26)] + np.array([0.0, 0.02, 0.0]))
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2)
    page.mouse.move(x1, y1)
    page.mouse.up()
    page.wait_for_function("document.getElementById('status').textContent.startsWith('placed')")
    page.click("#save")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
    page.screenshot(path=str(folder / "picker.png"))
    page.close()
    marks = load_landmarks(out, skin.faces, skin.n_vertices)
    got = marks.positions(skin.neutral, skin.faces)
    assert np.linalg.norm(got[dlib(30)] - nose) < 0.003  # undone: back where it was
    moved = got[dlib(26)] - points[dlib(26)]
    assert 0.012 < moved[1] < 0.03  # dragged up by about 2 cm
    others = [i for i in range(51) if i != dlib(26)]
    assert np.abs(got[others] - points[others]).max() < 1e-6
    assert (folder / "picker.png").stat().st_size > 10_000


def test_the_server_serves_only_its_page_and_api(picker):
    url, _, _ = picker

    origin = url.rstrip("/")

    def status(path, data=None, headers=None):
        try:
            sent = {"Content-Type": "application/json", "Origin": origin} if data else {}
            req = urllib.request.Request(url.rstrip("/") + path, data=data, headers={**sent, **(headers or {})})
            with urllib.request.urlopen(req, timeout=20) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    assert status("/")[0] == 200
    assert status("/../../etc/passwd")[0] == 404
    assert status("/%2e%2e/%2e%2e/etc/passwd")[0] == 404
    assert status("/app/avatars/picker.py")[0] == 404
    assert status("/api/view.png?yaw=0&pitch=0&zoom=1&w=99999&h=100")[0] == 400
    assert status("/api/view.png?yaw=nan&pitch=0&zoom=1&w=100&h=100")[0] == 400
    assert status("/api/place", json.dumps({"index": 99, "u": 1, "v": 1, "w": 100, "h": 100, "yaw": 0,
                                             "pitch": 0, "zoom": 1}).encode())[0] == 400
    assert status("/api/place", b"x" * 10000)[0] == 400
    assert status("/api/place", b"[1, 2]")[0] == 400
    assert url.startswith("http://127.0.0.1:")
    # DNS rebinding and cross-site requests: another Host, or a change from another origin or none, is refused
    port = url.rstrip("/").rsplit(":", 1)[1]
    assert status("/", headers={"Host": "evil.example"})[0] == 403
    assert status("/api/state", headers={"Host": f"evil.example:{port}"})[0] == 403
    assert status("/", headers={"Host": f"localhost:{port}"})[0] == 200
    assert status("/api/undo", b"{}", headers={"Origin": "http://evil.example"})[0] == 403
    assert status("/api/undo", b"{}", headers={"Origin": ""})[0] == 403
    code, body = status("/api/undo", b"{}")
    assert code == 200, body
